"""The plant's checkpoint: its whole state at each step, written in place so that a restarted plant
resumes where the killed one was. No ROS import.

What is saved, just before the outlet y_k of step k is published (so that a plant that dies after
the checkpoint publishes y_k again, identical, and one that dies before it resumes at k-1, which
nothing has seen the end of): the simulator (slug train, particles, tempering medium, both random
generators, the outlet cache), the runner (step, applied setpoint, the measured outputs and the
noise generator) and the loop's counters and command-authority state (misses, held steps, the
last accepted step, the last sequence number accepted from each signer, so that no old setpoint
can be replayed to the new plant).

How: a snapshot of the whole state every SNAPSHOT_EVERY steps, and at every step a small record
in a step log (the setpoint that step applied, the loop's counters). The simulator is
deterministic for a seed and its inputs, so a resume restores the newest snapshot and replays the
records after it through the same code (:func:`resume_state`): bit for bit the state the killed
plant had, for the cost of a record per step (a snapshot copies about 0.5 MB of particles; it
would cost some 15 % of a plant step if taken at each). ``sfc bench --only '*restarts*'``:
``checkpoint_ms_per_step`` (amortised), ``checkpoint_share_of_step``.

The file (:class:`CheckpointFile`) is memory-mapped: a header, the step log (LOG_RECORDS records,
a step's at its number modulo LOG_RECORDS) and two snapshot slots. A snapshot goes to the slot that
does not hold the newest: it marks the slot empty, copies the state in and then writes the slot's
sequence number; a record likewise marks itself empty, is copied and then gets its step. Stores to
a shared mapping reach the page cache in program order, so a process killed at any point leaves the
previous snapshot or record whole, and the record of a step is written before its snapshot (a
snapshot cut off leaves the older one and every record since, which the log holds: twice
SNAPSHOT_EVERY and more). No system call per step. It survives the death of the plant's process,
which is what it is for; it is not synced to the disk at each step, so it does not survive the
machine's (a restart of the host starts a new run).

A snapshot larger than the slots (more particles than ever before) grows the file: a new one with
slots twice the size (and the step log) is written beside it and renamed over it, atomically too.
"""
from __future__ import annotations

import dataclasses
import json
import math
import mmap
import os
import struct
from typing import Dict, Mapping, Optional, Tuple

import numpy as np

from sfc_plant.sim.simulator import SLUG_FIELDS

MAGIC = b"SFCCKPT1"
#: header: magic, slot size [bytes]
_HEADER = struct.Struct("<8sQ")
HEADER_BYTES = 4096
#: slot head: sequence number (0 = empty or being written), payload length [bytes]
_SLOT = struct.Struct("<QQ")
SLOT_HEAD_BYTES = 64
#: payload head: lengths of the meta JSON and of the array table JSON [bytes]
_PAYLOAD_HEAD = struct.Struct("<QQ")
MIN_SLOT_BYTES = 1 << 20
#: the step log between two snapshots: records of what each step applied and the loop's counters
LOG_RECORDS = 64
LOG_RECORD_BYTES = 4096
_RECORD = struct.Struct("<QQ")       # step + 1 (0 = empty or being written), payload length
LOG_BYTES = LOG_RECORDS * LOG_RECORD_BYTES
#: a full snapshot every this many steps (the log holds twice as many and more)
SNAPSHOT_EVERY = 25
#: checkpoint format of the plant (bumped when its meta changes)
PLANT_CHECKPOINT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint file that cannot be read (one line naming the file)."""


def _align(n: int) -> int:
    return (n + 7) & ~7


class Gather:
    """An array that is the concatenation of segments (float64 views): written into the file's
    mapping without a gathered copy first."""

    dtype = np.dtype(np.float64)

    def __init__(self, segments):
        self.segments = [np.asarray(x, dtype=np.float64) for x in segments]
        n = sum(x.size for x in self.segments)
        self.shape = (n,)
        self.nbytes = n * 8

    def write_into(self, dest: np.ndarray) -> None:
        if self.segments:
            np.concatenate(self.segments, out=dest.view(np.float64))


def _layout(meta, arrays: Mapping[str, np.ndarray]) -> Tuple[bytes, bytes, int, int]:
    """(meta JSON, array table JSON, offset of the arrays in the payload, payload length). ``meta``:
    a JSON-able dict, or its JSON already encoded (bytes). The table holds name -> [dtype, shape,
    offset from the arrays' start]."""
    table, off = {}, 0
    for name, a in arrays.items():
        table[name] = [a.dtype.str, list(a.shape), off]
        off = _align(off + a.nbytes)
    doc = meta if isinstance(meta, bytes) else json.dumps(meta, allow_nan=False, separators=(",", ":")).encode()
    tab = json.dumps(table, separators=(",", ":")).encode()
    start = _align(_PAYLOAD_HEAD.size + len(doc) + len(tab))
    return doc, tab, start, start + off


class CheckpointFile:
    """A checkpoint file of two slots (see the module docstring). ``write(meta, arrays)`` saves
    one; :func:`read_checkpoint` reads the newest."""

    def __init__(self, path: str, slot_bytes: int = MIN_SLOT_BYTES, fresh: bool = True):
        """``fresh``: a new, empty file (over any old one); else continue the one at ``path``
        (a resumed plant: its checkpoint stays until the next is whole)."""
        self.path = str(path)
        self._mm: Optional[mmap.mmap] = None
        self._buf: Optional[np.ndarray] = None
        self.sequence = 0
        self.slot_bytes = 0
        if fresh:
            self._create(max(int(slot_bytes), MIN_SLOT_BYTES))
        else:
            self._open()

    def _open(self) -> None:
        fd = os.open(self.path, os.O_RDWR)
        try:
            size = os.fstat(fd).st_size
            if size < HEADER_BYTES:
                raise CheckpointError(f"checkpoint {self.path}: {size} bytes, shorter than its header")
            mm = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        magic, slot_bytes = _HEADER.unpack_from(mm, 0)
        if magic != MAGIC or size != HEADER_BYTES + LOG_BYTES + 2 * (SLOT_HEAD_BYTES + slot_bytes):
            mm.close()
            raise CheckpointError(f"checkpoint {self.path}: not an sfc plant checkpoint")
        self._mm, self._buf, self.slot_bytes = mm, np.frombuffer(mm, dtype=np.uint8), slot_bytes
        self.sequence = max(_SLOT.unpack_from(mm, self._slot_offset(i))[0] for i in (0, 1))

    def _create(self, slot_bytes: int, payload: Optional[tuple] = None) -> None:
        """A new file of this slot size, holding ``payload`` (doc, table, length, arrays) in slot 0
        when given, renamed over ``path`` (atomic), and mapped."""
        tmp = f"{self.path}.new"
        size = HEADER_BYTES + LOG_BYTES + 2 * (SLOT_HEAD_BYTES + slot_bytes)
        with open(tmp, "wb") as fh:
            fh.truncate(size)
        fd = os.open(tmp, os.O_RDWR)
        try:
            mm = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        _HEADER.pack_into(mm, 0, MAGIC, slot_bytes)
        if self._mm is not None:             # grown: the step log goes with it
            mm[HEADER_BYTES:HEADER_BYTES + LOG_BYTES] = self._mm[HEADER_BYTES:HEADER_BYTES + LOG_BYTES]
        old, self._mm, self._buf, self.slot_bytes = self._mm, mm, np.frombuffer(mm, dtype=np.uint8), slot_bytes
        if payload is not None:
            self._fill(0, *payload)
        os.replace(tmp, self.path)
        if old is not None:
            old.close()

    def _slot_offset(self, i: int) -> int:
        return HEADER_BYTES + LOG_BYTES + i * (SLOT_HEAD_BYTES + self.slot_bytes)

    def append(self, step: int, doc: bytes) -> bool:
        """One step's record into the log (its place: ``step`` modulo LOG_RECORDS); False when it
        does not fit a record (the caller writes a snapshot instead)."""
        if len(doc) > LOG_RECORD_BYTES - _RECORD.size:
            return False
        base = HEADER_BYTES + (int(step) % LOG_RECORDS) * LOG_RECORD_BYTES
        mm = self._mm
        _RECORD.pack_into(mm, base, 0, 0)
        mm[base + _RECORD.size:base + _RECORD.size + len(doc)] = doc
        _RECORD.pack_into(mm, base, int(step) + 1, len(doc))      # the last store: the record is whole
        return True

    def _fill(self, slot: int, doc: bytes, tab: bytes, start: int, length: int,
              arrays: Mapping[str, np.ndarray]) -> None:
        base = self._slot_offset(slot)
        mm, buf = self._mm, self._buf
        _SLOT.pack_into(mm, base, 0, 0)                 # empty while it is written
        data = base + SLOT_HEAD_BYTES
        _PAYLOAD_HEAD.pack_into(mm, data, len(doc), len(tab))
        at = data + _PAYLOAD_HEAD.size
        mm[at:at + len(doc)] = doc
        mm[at + len(doc):at + len(doc) + len(tab)] = tab
        off = data + start
        for a in arrays.values():
            if isinstance(a, Gather):
                a.write_into(buf[off:off + a.nbytes])
            else:
                buf[off:off + a.nbytes] = a.reshape(-1).view(np.uint8)
            off += _align(a.nbytes)
        self.sequence += 1
        _SLOT.pack_into(mm, base, self.sequence, length)  # the last store: the slot is whole

    def write(self, meta, arrays: Mapping[str, np.ndarray]) -> None:
        """Save one checkpoint: ``meta`` a JSON-able dict (or its JSON, bytes), ``arrays`` by name."""
        arrays = {k: v if isinstance(v, Gather) else np.ascontiguousarray(v) for k, v in arrays.items()}
        layout = _layout(meta, arrays)
        if layout[-1] > self.slot_bytes:
            self._create(max(2 * self.slot_bytes, 2 * layout[-1]), (*layout, arrays))
            return
        # the slot that does not hold the newest checkpoint (slot 0 first)
        seqs = [_SLOT.unpack_from(self._mm, self._slot_offset(i))[0] for i in (0, 1)]
        self._fill(1 if seqs[0] > seqs[1] else 0, *layout, arrays)

    def close(self) -> None:
        if self._mm is not None:
            self._buf = None
            self._mm.close()
            self._mm = None


def read_checkpoint(path: str) -> Tuple[dict, Dict[str, np.ndarray]]:
    """(meta, arrays) of the newest whole checkpoint in ``path`` (arrays copied out);
    FileNotFoundError when there is no file, CheckpointError when it holds none."""
    with open(path, "rb") as fh:
        data = fh.read()
    if len(data) < HEADER_BYTES:
        raise CheckpointError(f"checkpoint {path}: {len(data)} bytes, shorter than its header")
    magic, slot_bytes = _HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise CheckpointError(f"checkpoint {path}: not an sfc plant checkpoint (magic {magic!r})")
    slots = []
    for i in (0, 1):
        base = HEADER_BYTES + LOG_BYTES + i * (SLOT_HEAD_BYTES + slot_bytes)
        if base + SLOT_HEAD_BYTES > len(data):
            continue
        seq, length = _SLOT.unpack_from(data, base)
        if seq and length <= slot_bytes and base + SLOT_HEAD_BYTES + length <= len(data):
            slots.append((seq, base + SLOT_HEAD_BYTES, length))
    for seq, start, length in sorted(slots, reverse=True):
        try:
            n_doc, n_tab = _PAYLOAD_HEAD.unpack_from(data, start)
            at = start + _PAYLOAD_HEAD.size
            meta = json.loads(data[at:at + n_doc])
            table = json.loads(data[at + n_doc:at + n_doc + n_tab])
            first = start + _align(_PAYLOAD_HEAD.size + n_doc + n_tab)
            arrays = {}
            for name, (dtype, shape, off) in table.items():
                a = np.frombuffer(data, dtype=np.dtype(dtype), count=int(np.prod(shape, dtype=np.int64)),
                                  offset=first + int(off))
                arrays[name] = a.reshape(shape).copy()
            return meta, arrays
        except (ValueError, KeyError, TypeError, struct.error):
            continue
    raise CheckpointError(f"checkpoint {path}: no whole checkpoint in it")


def read_log(path: str) -> Dict[int, dict]:
    """Step -> its whole record in the step log of ``path`` ({} when there is none)."""
    with open(path, "rb") as fh:
        fh.seek(HEADER_BYTES)
        data = fh.read(LOG_BYTES)
    out = {}
    for i in range(len(data) // LOG_RECORD_BYTES):
        base = i * LOG_RECORD_BYTES
        step_plus, n = _RECORD.unpack_from(data, base)
        if not step_plus or n > LOG_RECORD_BYTES - _RECORD.size:
            continue
        try:
            doc = json.loads(data[base + _RECORD.size:base + _RECORD.size + n])
        except ValueError:
            continue
        if isinstance(doc, dict) and doc.get("step") == step_plus - 1:
            out[step_plus - 1] = doc
    return out


# --------------------------------------------------------------------------------- the plant
def plant_state(loop) -> Tuple[dict, Dict[str, np.ndarray]]:
    """(meta, arrays) of a :class:`sfc_plant.lockstep.PlantLoop` at its current step: the
    simulator's state document and what the runner and the loop add (see the module docstring)."""
    from sfc_plant.sim import Simulator

    r = loop.runner
    st = r.sim.get_state(copy=False)
    sim_meta, arrays = Simulator.state_document(st)
    arrays["particles"] = Gather(st["particle_segments"])
    # the slug fields as one block (one copy, one table entry, instead of one per field)
    arrays["slugs"] = np.stack([arrays.pop("slug_" + f) for f in SLUG_FIELDS])
    meta = {
        "format": "sfc-plant-checkpoint", "version": PLANT_CHECKPOINT_VERSION,
        "sim": sim_meta,
        "runner": {"step": int(r.step), "t0": float(r.t0), "sample_time_s": r.sample_time_s,
                   "applied": _flows_dict(r.applied), "noise_rng": r._noise_rng.bit_generator.state},
        **loop_counters(loop),
    }
    arrays["runner_y"] = np.asarray(r.y, dtype=float)
    return meta, arrays


def loop_counters(loop) -> dict:
    """The loop's counters and command-authority state (JSON-able): a snapshot's and each step
    record's."""
    a = loop.authority
    return {
        "loop": {"misses": loop.misses, "held_steps": loop.held_steps,
                 "last_accepted_step": loop.last_accepted_step,
                 "last_clock_s": loop.last_clock_s if math.isfinite(loop.last_clock_s) else None,
                 "last_hold_reason": loop.last_hold_reason,
                 "last_feed": None if loop.last_feed is None else list(dataclasses.astuple(loop.last_feed))},
        "authority": {"command_mode": a.command_mode, "accepted": a.accepted, "refused": a.refused,
                      "refusals": dict(a.refusals),
                      "last_sequence": {} if a.verifier is None else dict(a.verifier.last_sequence)},
    }


def _flows_dict(f) -> dict:
    return {"q_pm_m3s": f.q_pm_m3s, "q_air_m3s": f.q_air_m3s, "q_tm_m3s": f.q_tm_m3s, "source": f.source,
            "step": f.step, "controller_id": f.controller_id, "sequence": f.sequence}


class PlantCheckpointer:
    """The loop's ``checkpointer``: saves the plant's state at each step to one
    :class:`CheckpointFile`: a snapshot of the whole state every SNAPSHOT_EVERY steps (and at the
    first call), and at the steps between, one record in the step log: the setpoint the step
    applied and the loop's counters. A resume restores the newest snapshot and replays the
    records after it through the same deterministic simulator (:func:`resume_state`): the state at
    each step, for a small record's cost. The model parameters, the same at every step, are
    encoded once."""

    def __init__(self, path: str, resume: bool = False):
        self.file = CheckpointFile(path, fresh=not resume)
        self.path = self.file.path
        self._params = None
        self._params_json = b""
        self._snapshot_step: Optional[int] = None
        self.snapshots = 0
        self.records = 0

    def __call__(self, loop) -> None:
        k = int(loop.runner.step)
        # the record first: a snapshot cut off by a kill leaves the older one and every record
        rec = {"step": k, "applied": _flows_dict(loop.runner.applied), **loop_counters(loop)}
        fits = self.file.append(k, json.dumps(rec, allow_nan=False, separators=(",", ":")).encode())
        self.records += fits
        last = self._snapshot_step
        if fits and last is not None and last <= k < last + SNAPSHOT_EVERY:
            return
        self._snapshot(loop)
        self._snapshot_step = k
        self.snapshots += 1

    def _snapshot(self, loop) -> None:
        meta, arrays = plant_state(loop)
        params = meta["sim"].pop("params")
        if params != self._params:
            self._params = params
            self._params_json = json.dumps(params, allow_nan=False, separators=(",", ":")).encode()
        rest = json.dumps(meta, allow_nan=False, separators=(",", ":")).encode()
        self.file.write(b'{"sim_params":' + self._params_json + b"," + rest[1:], arrays)

    def close(self) -> None:
        self.file.close()


def read_plant_checkpoint(path: str) -> Tuple[dict, Dict[str, np.ndarray]]:
    """(meta, arrays) of the newest plant checkpoint in ``path``; CheckpointError naming the file
    when it holds none or another kind of state."""
    meta, arrays = read_checkpoint(path)
    if not isinstance(meta, dict) or meta.get("format") != "sfc-plant-checkpoint":
        raise CheckpointError(f"checkpoint {path}: not a plant checkpoint")
    if meta.get("version") != PLANT_CHECKPOINT_VERSION:
        raise CheckpointError(f"checkpoint {path}: version {meta.get('version')!r}, this sfc reads "
                              f"{PLANT_CHECKPOINT_VERSION}")
    try:
        meta["sim"]["params"] = meta.pop("sim_params")
    except (KeyError, TypeError):
        raise CheckpointError(f"checkpoint {path}: incomplete plant checkpoint (no model parameters)") from None
    return meta, arrays


def resume_state(path: str, feed, schedule, noise_std):
    """(runner, counters) a restarted plant resumes with: the newest snapshot in ``path``, then
    every step record after it in order, each step's applied setpoint replayed through the
    runner; ``counters`` (:func:`loop_counters`) of the last step reached, for
    :func:`restore_loop`. CheckpointError naming the file when it holds no snapshot."""
    from sfc_plant.plant_core import Flows

    meta, arrays = read_plant_checkpoint(path)
    runner = restore_runner(meta, arrays, feed, schedule, noise_std, path)
    counters = {"loop": meta["loop"], "authority": meta["authority"]}
    log = read_log(path)
    while runner.step + 1 in log:
        rec = log[runner.step + 1]
        try:
            flows = Flows(**rec["applied"])
            runner.advance(flows)
            counters = {"loop": rec["loop"], "authority": rec["authority"]}
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"checkpoint {path}: step record {runner.step + 1} unreadable ({exc})") from None
    return runner, counters


def restore_runner(meta: dict, arrays: Mapping[str, np.ndarray], feed, schedule, noise_std, source: str):
    """The :class:`sfc_plant.plant_core.PlantRunner` of a checkpoint, with the node's feed,
    schedule and measurement noise (its configuration: :func:`sfc_plant.config.resume_runner`)."""
    from sfc_plant.plant_core import Flows, PlantRunner
    from sfc_plant.sim import PlantParams, Simulator

    arrays = dict(arrays)
    slugs = arrays.pop("slugs", None)
    if slugs is None or slugs.ndim != 2 or slugs.shape[0] != len(SLUG_FIELDS):
        raise CheckpointError(f"checkpoint {source}: no slug block of {len(SLUG_FIELDS)} fields")
    arrays.update({"slug_" + f: slugs[i] for i, f in enumerate(SLUG_FIELDS)})
    st = Simulator.state_from_document(meta["sim"], arrays, source)
    sim = Simulator(PlantParams.from_dict(st["params"], source=str(source)), seed=st["seed"])
    sim.set_state(st)
    rm = meta["runner"]
    applied = Flows(**rm["applied"])
    runner = PlantRunner(sim, applied, feed, schedule, rm["sample_time_s"], noise_std, seed=0)
    runner._noise_rng.bit_generator.state = rm["noise_rng"]
    runner.t0 = float(rm["t0"])
    runner.step = int(rm["step"])
    runner.y = np.array(arrays["runner_y"], dtype=float)
    return runner


def restore_loop(loop, meta: dict) -> None:
    """Put a checkpoint's counters and command-authority state into a new loop (whose runner is
    the checkpoint's)."""
    from sfc_plant.plant_core import Feed

    lm, am = meta["loop"], meta["authority"]
    loop.misses = int(lm["misses"])
    loop.held_steps = int(lm["held_steps"])
    loop.last_accepted_step = int(lm["last_accepted_step"])
    loop.last_clock_s = -math.inf if lm["last_clock_s"] is None else float(lm["last_clock_s"])
    loop.last_hold_reason = str(lm["last_hold_reason"])
    loop.last_feed = None if lm["last_feed"] is None else Feed(*lm["last_feed"])
    a = loop.authority
    a.command_mode = am["command_mode"]
    a.accepted, a.refused = int(am["accepted"]), int(am["refused"])
    a.refusals.update({str(k): int(v) for k, v in am["refusals"].items()})
    if a.verifier is not None:
        a.verifier.last_sequence.update({str(k): int(v) for k, v in am["last_sequence"].items()})
    loop.resumed_step = loop.runner.step
