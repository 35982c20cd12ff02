"""Rewrite a truncated bag (recorder killed) into a complete one, like ``ros2 bag reindex``.

    sfc repair BAG OUT_DIR          (or python -m sfc_bags.repair BAG OUT_DIR)

Everything the reader recovers (up to the last complete chunk) is written to a new bag with the
same topics, types, definitions, QoS and type hashes; the result has a summary, indexes and a
final metadata.yaml, so every tool (rosbags, ros2 bag, Foxglove) opens it. OUT_DIR must not exist
or be an empty directory: an existing bag is never replaced. The new bag is built in a temporary
directory beside OUT_DIR and renamed at the end, so a failure (disk full, read-only directory,
Ctrl-C) leaves nothing at OUT_DIR. Problems give one line and exit code 2.

``--sim-time``: also rewrite a receive-time bag (a recorder without ``use_sim_time``) in sim time:
every message gets the log time of the latest /clock before it (:mod:`sfc_bags.simtime`, what the
recorder does with ``use_sim_time``); the publish times stay.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sfc_contract.outputs import OutputError, staged_directory

from .reader import BagError, open_bag
from .writer import BagWriteError, BagWriter


def repair(src, dst, compression: str = "zstd", sim_time: bool = False) -> int:
    """Copy the recoverable messages of ``src`` into a new complete bag ``dst`` (absent or empty;
    built beside it and renamed at the end); returns the count. BagError for a bad source,
    OutputError for an output that cannot be written."""
    r = open_bag(src)
    with staged_directory(dst) as tmp:
        try:
            return _copy(r, tmp, Path(dst).name, compression, sim_time)
        except BagWriteError as exc:     # name the output, not the staging directory
            raise OutputError(dst, exc.problem, exc.errno) from None


def _copy(r, dst, name: str, compression: str, sim_time: bool = False) -> int:
    custom = {}
    if r.metadata:
        custom = {k: v for k, v in (r.metadata.get("custom_data") or {}).items()
                  if not k.startswith("sfc_mcap_") and k != "sfc_finalized"}
    custom["sfc_repaired_from"] = f"{r.path} ({r.problem or 'complete'})"
    if sim_time:
        custom["sfc_log_time"] = "sim time (/clock), rewritten from receive time"
    w = BagWriter(dst, compression=compression, custom_data=custom, name=name)
    try:
        for t in r.topics.values():
            w.add_topic(t.name, t.type, t.offered_qos_profiles or None, type_hash=t.type_hash,
                        definition=t.definition, serialization_format=t.serialization_format)
        n = 0
        messages = r.messages()
        if sim_time:
            messages = _in_sim_time(messages)
        for m in messages:
            w.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns, m.sequence)
            n += 1
    finally:
        w.close()
    return n


def _in_sim_time(messages):
    """The messages (in receive-time order) with the log time of the latest /clock before each
    (the first /clock's for those before it)."""
    import dataclasses

    from sfc_contract.topics import CLOCK

    from .simtime import SimLogTime, clock_ns

    sim = SimLogTime()
    for m in messages:
        if m.topic == CLOCK:
            t = clock_ns(m.data)
            first = not sim.started
            sim.clock(m.log_time_ns, t)
            if first:
                for held in sim.release():
                    yield dataclasses.replace(held, log_time_ns=t)
            yield dataclasses.replace(m, log_time_ns=t)
            continue
        t = sim.time_of(m.log_time_ns)
        if t is None:
            sim.hold(m)
            continue
        yield dataclasses.replace(m, log_time_ns=t)
    for held in sim.release():           # no /clock at all
        yield dataclasses.replace(held, log_time_ns=0)


def main(argv=None) -> int:
    from .cli import output_dir_problem

    ap = argparse.ArgumentParser(prog="sfc repair", description=__doc__.split("\n")[0])
    ap.add_argument("bag", help="the truncated bag (directory or .mcap file)")
    ap.add_argument("out", help="the bag directory to write (must not exist, or be empty)")
    ap.add_argument("--sim-time", action="store_true",
                    help="also rewrite the log times in sim time (the latest /clock before each message)")
    a = ap.parse_args(argv)

    def err(msg) -> int:
        print(f"sfc repair: {msg}", file=sys.stderr)
        return 2

    if (problem := output_dir_problem(a.out)):
        return err(problem)
    try:
        n = repair(a.bag, a.out, sim_time=a.sim_time)
    except (BagError, FileExistsError, ValueError, OutputError) as exc:
        return err(exc)
    except OSError as exc:
        return err(f"{exc.filename or a.out}: {exc.strerror or exc}")
    print(f"wrote {n} messages to {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
