"""rosbag2 bag writer core: metadata.yaml + one MCAP file, no ROS import.

Layout written (what ``ros2 bag record -s mcap`` of ROS 2 Jazzy writes):

    <bag_dir>/metadata.yaml        rosbag2_bagfile_information, version 9
    <bag_dir>/<bag_name>_0.mcap    profile "ros2"; one ros2msg schema per type carrying the full
                                   concatenated definition; one cdr channel per topic with the
                                   channel metadata rosbag2 writes (offered_qos_profiles,
                                   topic_type_hash); zstd-compressed chunks; at close a summary
                                   and a "rosbag2" metadata record (serialized_metadata).

Crash safety: messages are collected in the current chunk; a chunk is compressed, written and the
file flushed to the operating system when it exceeds ``chunk_size`` bytes, is older than
``flush_interval_s`` (``maybe_flush`` is cheap; call it from a timer) or, with ``boundary_topic``
set, when a message of that topic arrives (the recorder uses the plant's /sfc/plant/outlet: one
chunk per control step).  A SIGKILL therefore loses at most the chunk being built.  metadata.yaml
is rewritten atomically (counts of the flushed messages, ``custom_data.sfc_finalized: "false"``)
after a flush at most every ``flush_interval_s`` and finally at close (``"true"``), so even a
killed bag has a metadata.yaml that never claims more than is on disk.

File-system failures (no space left, a read-only or vanished directory, an I/O error) raise
:class:`BagWriteError`, one line naming the path and the problem. A failure while writing leaves
the bag readable: the MCAP file is cut back to the end of its last complete chunk (a footer-less
file that the reader and ``sfc repair`` recover), metadata.yaml keeps the counts on disk and says
``sfc_stopped_by``; the writer then refuses further writes and ``close`` only releases the file.

MCAP chunk compression is a storage option in rosbag2, not bag compression: ``compression_format``
and ``compression_mode`` in metadata.yaml stay empty (a non-empty value would tell ``ros2 bag play``
to decompress whole files or messages); the chunk compression is recorded in ``custom_data``.
"""
from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import yaml
from mcap.writer import CompressionType, Writer

from sfc_contract.outputs import OutputError
from sfc_contract.outputs import os_problem as _problem

from . import msgdefs

ROSBAG2_VERSION = 9
ROS_DISTRO = "jazzy"
LIBRARY = "sfc_bags (mcap python writer)"

# rmw "infinite" duration as rosbag2 serialises it
INFINITE_S = 9223372036
INFINITE_NS = 854775807

COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class BagWriteError(OutputError):
    """A bag could not be created or written; ``str()`` is one line naming the path and the
    problem (``errno`` is the operating system's, e.g. ENOSPC)."""


class _File:
    """The MCAP stream: buffered in memory, written with os.write at each ``flush`` (the chunk
    boundaries), so that a failed write can be cut back to the last complete chunk."""

    def __init__(self, path: Path):
        self.path = path
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._buf = bytearray()
        self.written = 0

    def write(self, data) -> int:
        self._buf += data
        return len(data)

    def tell(self) -> int:
        return self.written + len(self._buf)

    def flush(self) -> None:
        view = memoryview(self._buf)
        try:
            while view.nbytes:
                n = os.write(self.fd, view)
                self.written += n
                view = view[n:]
        finally:
            view.release()
        self._buf.clear()

    def discard(self) -> None:
        self._buf.clear()

    def truncate(self, offset: int) -> None:
        self._buf.clear()
        os.ftruncate(self.fd, offset)
        self.written = offset

    def fsync(self) -> None:
        os.fsync(self.fd)

    def close(self) -> None:
        if self.fd >= 0:
            fd, self.fd = self.fd, -1
            os.close(fd)


def qos_dict(history: str = "keep_last", depth: int = 10, reliability: str = "reliable",
             durability: str = "volatile", deadline_ns: int = 0, lifespan_ns: int = 0,
             liveliness: str = "automatic", liveliness_lease_duration_ns: int = 0,
             avoid_ros_namespace_conventions: bool = False) -> dict:
    """One offered QoS profile in the rosbag2 v9 serialisation (string enum names)."""
    def dur(ns: int) -> dict:
        if ns is None or ns < 0 or ns >= 2**63 - 1:
            return {"sec": INFINITE_S, "nsec": INFINITE_NS}
        return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}

    for what, val, allowed in (("history", history, {"keep_last", "keep_all", "system_default", "unknown"}),
                               ("reliability", reliability, {"reliable", "best_effort", "system_default",
                                                             "best_available", "unknown"}),
                               ("durability", durability, {"volatile", "transient_local", "system_default",
                                                           "best_available", "unknown"}),
                               ("liveliness", liveliness, {"automatic", "manual_by_topic", "system_default",
                                                           "best_available", "unknown"})):
        if val not in allowed:
            raise ValueError(f"QoS {what} {val!r} is not one of {sorted(allowed)}")
    return {
        "history": history, "depth": int(depth), "reliability": reliability, "durability": durability,
        "deadline": dur(deadline_ns), "lifespan": dur(lifespan_ns), "liveliness": liveliness,
        "liveliness_lease_duration": dur(liveliness_lease_duration_ns),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }


@dataclass
class _Topic:
    name: str
    type: str
    channel_id: int
    qos: list
    type_hash: str
    serialization_format: str = "cdr"
    count: int = 0          # written (may be unflushed)
    flushed_count: int = 0  # on disk
    meta_count: int = 0     # in metadata.yaml


@dataclass
class _Span:
    start: int | None = None
    end: int | None = None

    def add(self, t: int) -> None:
        self.start = t if self.start is None else min(self.start, t)
        self.end = t if self.end is None else max(self.end, t)


class BagWriter:
    """Write a rosbag2 (MCAP storage) bag directory from serialized CDR messages.

    >>> w = BagWriter("bags/runs/demo")
    >>> w.add_topic("/sfc/plant/outlet", "sfc_interfaces/msg/OutletMeasurement", [qos_dict()])
    >>> w.write("/sfc/plant/outlet", cdr_bytes, log_time_ns)
    >>> w.close()
    """

    def __init__(self, bag_dir, *, compression: str = "zstd", chunk_size: int = 256 * 1024,
                 flush_interval_s: float = 1.0, ament_prefixes: tuple[str, ...] = (),
                 custom_data: dict | None = None, boundary_topic: str | None = None,
                 name: str | None = None, resume: bool = False):
        """``resume``: continue the bag already in ``bag_dir`` (a restarted recorder): what its
        file holds (up to its last complete chunk) is copied into a new file, which replaces the
        old one once the copy is written, and the recording goes on in it (:meth:`_continue`)."""
        self.bag_dir = Path(bag_dir)
        old = self._old_bag() if resume else None
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression {compression!r} is not one of {sorted(COMPRESSIONS)}")
        if chunk_size < 1024:
            raise ValueError(f"chunk_size {chunk_size} bytes is too small (>= 1024)")
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        try:
            if self.bag_dir.exists() and not self.bag_dir.is_dir():
                raise BagWriteError(self.bag_dir, "exists and is not a directory")
            if old is None and self.bag_dir.exists() and any(self.bag_dir.iterdir()):
                raise FileExistsError(f"bag directory {self.bag_dir} exists and is not empty")
            self.bag_dir.mkdir(parents=True, exist_ok=True)
        except (FileExistsError, BagWriteError):
            raise
        except OSError as exc:
            raise BagWriteError(exc.filename or self.bag_dir,
                                f"cannot create the bag directory ({_problem(exc)})",
                                exc.errno) from None
        self.boundary_topic = boundary_topic or None
        self.compression = compression
        self.chunk_size = int(chunk_size)
        self.flush_interval_s = float(flush_interval_s)
        self.ament_prefixes = tuple(ament_prefixes)
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        # the bag's name (the MCAP file's stem): the directory's, unless the directory is a
        # staging one renamed at the end (sfc repair)
        self.file_name = old.path.name if old is not None else f"{name or self.bag_dir.name}_0.mcap"
        self.path = self.bag_dir / self.file_name
        #: a continued bag: (topic, data) -> how many of the old file's messages are those bytes
        self._old_messages: dict = {}
        self.continued_from = 0             # messages copied from the old file
        self.metadata_path = self.bag_dir / "metadata.yaml"
        self._lock = threading.RLock()
        self.failed: BagWriteError | None = None
        self.closed = False
        target = self.path if old is None else self.bag_dir / (self.file_name + ".continued")
        try:
            if old is not None:
                target.unlink(missing_ok=True)       # a copy a killed restart left
            self._fh = _File(target)
        except OSError as exc:
            raise BagWriteError(target, f"cannot create ({_problem(exc)})", exc.errno) from None
        # chunk boundaries are ours (size/time/boundary topic): give mcap an unreachable chunk size
        self._mcap = Writer(self._fh, chunk_size=1 << 62, compression=COMPRESSIONS[compression],
                            enable_crcs=True)
        self._mcap.start(profile="ros2", library=LIBRARY)
        self._good_offset = 0           # end of the last complete record written to the file
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self._pending_bytes = 0
        self._last_flush = time.monotonic()
        self._span = _Span()
        self._flushed_span = _Span()
        self._pending_span = _Span()
        self.chunks_flushed = 0
        self._meta_dirty = False
        self._last_meta = -math.inf
        try:
            self._fh.flush()
            self._good_offset = self._fh.written
            if old is not None:
                self._continue(old, target)
            self._write_metadata(finalized=False)
        except OSError as exc:
            self._fh.close()
            raise BagWriteError(getattr(exc, "filename", None) or self.bag_dir,
                                f"cannot write ({_problem(exc)})", exc.errno) from None

    def _old_bag(self):
        """The bag a restarted recorder continues (None when the directory holds none yet)."""
        from .reader import BAD_FILE_ERRORS, BagError, open_bag

        if not self.bag_dir.is_dir() or not any(self.bag_dir.glob("*.mcap")):
            return None
        try:
            return open_bag(self.bag_dir)
        except (BagError, *BAD_FILE_ERRORS) as exc:
            raise BagWriteError(self.bag_dir, f"cannot continue the bag in it ({exc})") from None

    def _continue(self, old, target: Path) -> None:
        """Copy the old file's topics and messages into this one, write it, and put it in the old
        file's place (atomic: until then the old file stays). The copied messages are remembered,
        so that the writers' history, which a restarted recorder is sent, is not written twice."""
        for t in old.topics.values():
            self.add_topic(t.name, t.type, t.offered_qos_profiles or None, type_hash=t.type_hash,
                           definition=t.definition, serialization_format=t.serialization_format)
        for m in old.messages():
            self.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns, m.sequence)
            key = (m.topic, bytes(m.data))
            self._old_messages[key] = self._old_messages.get(key, 0) + 1
            self.continued_from += 1
        self.flush(metadata=False)
        os.replace(target, self.path)
        self._fh.path = self.path
        kept = old.problem or "complete"
        before = (old.metadata or {}).get("custom_data") or {}
        # the earlier restarts' lines stay (the new recorder's own custom data has none)
        self.custom_data.update({k: str(v) for k, v in before.items() if k.startswith("sfc_recorder_restart")})
        runs = int(self.custom_data.get("sfc_recorder_restarts", "0")) + 1
        self.custom_data["sfc_recorder_restarts"] = str(runs)
        self.custom_data[f"sfc_recorder_restart_{runs}"] = (
            f"continued by a restarted recorder: {self.continued_from} messages kept from the killed "
            f"one's file ({kept})")

    def recorded_before(self, topic: str, data) -> bool:
        """A continued bag: whether these bytes on this topic are one of the old file's messages
        (each one answers True once: the writers' history sends it again at most once)."""
        key = (topic, bytes(data))
        n = self._old_messages.get(key, 0)
        if n <= 0:
            return False
        if n == 1:
            del self._old_messages[key]
        else:
            self._old_messages[key] = n - 1
        return True

    # ------------------------------------------------------------------ topics
    def add_topic(self, name: str, type_name: str, qos_profiles: list | None = None,
                  type_hash: str | None = None, definition: str | None = None,
                  serialization_format: str = "cdr") -> int:
        """Register a topic (idempotent for the same type); returns the MCAP channel id."""
        type_name = msgdefs.normalize_type(type_name)
        with self._lock:
            self._check_open()
            if name in self._topics:
                t = self._topics[name]
                if t.type != type_name:
                    raise ValueError(f"topic {name} is already recorded as {t.type}, not {type_name}")
                return t.channel_id
            if type_name not in self._schemas:
                text = definition if definition is not None else msgdefs.full_definition(
                    type_name, self.ament_prefixes)
                self._schemas[type_name] = self._mcap.register_schema(
                    name=type_name, encoding="ros2msg", data=text.encode("utf-8"))
            if not type_hash:
                type_hash = msgdefs.type_hash(type_name, self.ament_prefixes)
            qos = list(qos_profiles) if qos_profiles else [qos_dict()]
            meta = {"offered_qos_profiles": yaml.safe_dump(qos, sort_keys=False).strip(),
                    "topic_type_hash": type_hash}
            cid = self._mcap.register_channel(topic=name, message_encoding=serialization_format,
                                              schema_id=self._schemas[type_name], metadata=meta)
            self._topics[name] = _Topic(name, type_name, cid, qos, type_hash, serialization_format)
            self._meta_dirty = True
            return cid

    @property
    def topics(self) -> dict:
        return {n: (t.type, t.count) for n, t in self._topics.items()}

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self._topics.values())

    @property
    def flushed_message_count(self) -> int:
        """Messages in complete chunks on disk."""
        return sum(t.flushed_count for t in self._topics.values())

    # ---------------------------------------------------------------- messages
    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None,
              sequence: int = 0) -> None:
        with self._lock:
            self._check_open()
            t = self._topics.get(topic)
            if t is None:
                raise KeyError(f"topic {topic} was not added to bag {self.bag_dir}")
            log_time_ns = int(log_time_ns)
            if log_time_ns < 0:
                raise ValueError(f"negative log time {log_time_ns} ns on {topic}")
            self._mcap.add_message(channel_id=t.channel_id, log_time=log_time_ns, data=bytes(data),
                                   publish_time=int(publish_time_ns if publish_time_ns is not None
                                                    else log_time_ns),
                                   sequence=int(sequence) & 0xFFFFFFFF)
            if topic == self.boundary_topic and self._pending_bytes:
                self.flush()                # one chunk per step: what came before this message
            t.count += 1
            self._span.add(log_time_ns)
            self._pending_span.add(log_time_ns)
            self._pending_bytes += len(data) + 31
            if self._pending_bytes >= self.chunk_size:
                self.flush()
            elif time.monotonic() - self._last_flush >= self.flush_interval_s:
                self.flush()

    def maybe_flush(self) -> bool:
        """Flush if the current chunk is older than flush_interval_s (and rewrite a metadata.yaml
        left behind by throttled flushes); True if it flushed."""
        with self._lock:
            if self.closed or self.failed is not None:
                return False
            if time.monotonic() - self._last_flush < self.flush_interval_s:
                if self._meta_stale() and time.monotonic() - self._last_meta >= self.flush_interval_s:
                    self._guarded(self._write_metadata, False)
                return False
            self.flush(metadata=True)
            return True

    def flush(self, metadata: bool | None = None) -> None:
        """Close the current chunk, write it and flush the file; rewrite metadata.yaml when its
        counts changed (``metadata`` None: at most every flush_interval_s; True: now)."""
        with self._lock:
            self._check_open()
            self._guarded(self._flush, metadata)

    def _flush(self, metadata: bool | None) -> None:
        if self._pending_bytes:
            self._mcap.flush()              # finalises the chunk and flushes the stream
            self.chunks_flushed += 1
        self._fh.flush()
        self._good_offset = self._fh.written
        self._pending_bytes = 0
        self._last_flush = time.monotonic()
        for t in self._topics.values():
            t.flushed_count = t.count
        if self._pending_span.start is not None:
            self._flushed_span.add(self._pending_span.start)
            self._flushed_span.add(self._pending_span.end)
            self._pending_span = _Span()
        if self._meta_stale() and (metadata or (
                metadata is None and time.monotonic() - self._last_meta >= self.flush_interval_s)):
            self._write_metadata(finalized=False)

    def _meta_stale(self) -> bool:
        return self._meta_dirty or any(t.flushed_count != t.meta_count for t in self._topics.values())

    def _guarded(self, fn, *args):
        """Run a file operation; an OSError stops the bag where it was complete (see the module
        docstring) and is raised as BagWriteError."""
        try:
            return fn(*args)
        except OSError as exc:
            raise self._fail(exc) from None

    def _fail(self, exc: OSError) -> BagWriteError:
        where = getattr(exc, "filename", None) or self.path
        err = BagWriteError(where, f"{_problem(exc)}; recording stopped, the bag keeps the "
                                   f"{sum(t.flushed_count for t in self._topics.values())} messages "
                                   "written before", exc.errno)
        self.failed = err
        try:                                # cut the partial chunk: frees space, readable file
            self._fh.truncate(self._good_offset)
        except OSError:
            self._fh.discard()
        try:
            self._fh.close()
        except OSError:
            pass
        self.custom_data["sfc_stopped_by"] = _problem(exc)
        try:
            self._write_metadata(finalized=False)
        except OSError:                     # the previous metadata.yaml stays (it claims less)
            self.metadata_path.with_suffix(".yaml.tmp").unlink(missing_ok=True)
        return err

    def close(self) -> None:
        """Finish the MCAP (summary, indexes, rosbag2 metadata record) and metadata.yaml. After a
        write failure only releases the file (the bag stays as the failure left it)."""
        with self._lock:
            if self.closed:
                return
            if self.failed is not None:
                self.closed = True
                self._fh.close()
                return
            self._guarded(self._close)

    def _close(self) -> None:
        self._flush(metadata=False)
        meta = self.metadata(finalized=True)
        self._mcap.add_metadata("rosbag2", {
            "serialized_metadata": yaml.safe_dump(meta["rosbag2_bagfile_information"],
                                                  sort_keys=False),
            "ROS_DISTRO": ROS_DISTRO})
        self._mcap.finish()
        self._fh.flush()
        self._fh.fsync()
        self._good_offset = self._fh.written
        self._fh.close()
        self.closed = True
        self._write_metadata(finalized=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _check_open(self):
        if self.failed is not None:
            raise self.failed
        if self.closed:
            raise RuntimeError(f"bag {self.bag_dir} is closed")

    # ---------------------------------------------------------------- metadata
    def metadata(self, finalized: bool) -> dict:
        span = self._span if finalized else self._flushed_span
        counts = {n: (t.count if finalized else t.flushed_count) for n, t in self._topics.items()}
        start = span.start or 0
        duration = (span.end - span.start) if span.start is not None else 0
        total = sum(counts.values())
        custom = dict(self.custom_data)
        custom.update({"sfc_mcap_chunk_compression": self.compression,
                       "sfc_mcap_chunk_size": str(self.chunk_size),
                       "sfc_finalized": "true" if finalized else "false"})
        return {"rosbag2_bagfile_information": {
            "version": ROSBAG2_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": int(duration)},
            "starting_time": {"nanoseconds_since_epoch": int(start)},
            "message_count": int(total),
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.type,
                                    "serialization_format": t.serialization_format,
                                    "offered_qos_profiles": t.qos,
                                    "type_description_hash": t.type_hash},
                 "message_count": int(counts[t.name])}
                for t in self._topics.values()],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file_name],
            "files": [{"path": self.file_name,
                       "starting_time": {"nanoseconds_since_epoch": int(start)},
                       "duration": {"nanoseconds": int(duration)},
                       "message_count": int(total)}],
            "custom_data": custom,
            "ros_distro": ROS_DISTRO,
        }}

    def _write_metadata(self, finalized: bool) -> None:
        tmp = self.metadata_path.with_suffix(".yaml.tmp")
        text = yaml.safe_dump(self.metadata(finalized), sort_keys=False)
        try:
            tmp.write_text(text, encoding="utf-8")
            os.replace(tmp, self.metadata_path)
        except OSError as exc:
            if exc.filename is None:
                exc.filename = str(tmp)
            tmp.unlink(missing_ok=True)
            raise
        self._last_meta = time.monotonic()
        self._meta_dirty = False
        for t in self._topics.values():
            t.meta_count = t.count if finalized else t.flushed_count
