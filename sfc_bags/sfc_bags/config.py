"""Parameters of the recorder and replay nodes as dataclasses (no ROS import).

Each field is a node parameter (``sfc_contract.config.param``): ``sfc_ros.params.declare_config``
declares it with its descriptor, and sfc_bringup/config/recorder.yaml is checked against
:class:`RecorderConfig`. A string array parameter cannot be empty in ROS, so ``['']`` stands for
"none" (every topic, no custom data) and the dataclass holds an empty tuple.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Tuple

from sfc_contract.config import check_value, param, param_specs

COMPRESSION_CHOICES = ("zstd", "lz4", "none")


def _check(obj) -> None:
    def value(name):
        v = getattr(obj, name)
        return list(v) if isinstance(v, tuple) else v
    problems = [p for p in (check_value(s, value(s.name)) for s in param_specs(type(obj))) if p]
    if problems:
        raise ValueError(f"{type(obj).__name__}: " + "; ".join(problems))


def _regex(name: str, value: str):
    try:
        return re.compile(value) if value else None
    except re.error as exc:
        raise ValueError(f"parameter {name}={value!r} is not a valid regular expression: {exc}") from None


@dataclass
class RecorderConfig:
    """sfc_recorder: what to record, where, and how the MCAP file is chunked."""

    output_dir: str = param("", "bag directory to create (must not exist or be empty); '' = "
                                "bags/runs/run_<UTC time>")
    topics: Tuple[str, ...] = param((), "explicit topic names to record ([''] = every topic)",
                                    ros_default=[""])
    topic_regex: str = param("", "record only topics matching this Python regex ('' = no filter)")
    exclude_regex: str = param("^/parameter_events$",
                               "never record topics matching this regex ('' = exclude nothing)")
    compression: str = param("zstd", "MCAP chunk compression", choices=COMPRESSION_CHOICES)
    chunk_size_bytes: int = param(256 * 1024, "a chunk is written when its messages exceed this size "
                                              "[bytes]", lo=1024, hi=2**31 - 1)
    flush_interval_s: float = param(0.5, "a chunk is written at the latest after this wall time [s] "
                                         "(SIGKILL loses at most this)", lo=0.01, hi=3600.0)
    flush_on_topic: str = param("/sfc/plant/outlet",
                                "a chunk is also written when a message of this topic arrives (the "
                                "plant's step boundary: SIGKILL loses at most one control step); "
                                "'' = off")
    discovery_period_s: float = param(0.25, "period of the graph poll that subscribes new topics [s]",
                                      lo=0.01, hi=60.0)
    queue_depth: int = param(1000, "depth of a best-effort recording subscription (keep last); reliable ones "
                             "keep all", lo=1, hi=1_000_000)
    record_clock: bool = param(True, "record /clock even when topics/topic_regex would not select it")
    custom_data: Tuple[str, ...] = param((), "key=value pairs stored in metadata.yaml custom_data",
                                         ros_default=[""])
    include_hidden_topics: bool = param(False, "also record hidden topics (a path element starting "
                                               "with '_')")

    def __post_init__(self):
        self.topics = tuple(t for t in self.topics if t)
        self.custom_data = tuple(kv for kv in self.custom_data if kv)
        _check(self)
        self.include = _regex("topic_regex", self.topic_regex)
        self.exclude = _regex("exclude_regex", self.exclude_regex)
        for kv in self.custom_data:
            if "=" not in kv:
                raise ValueError(f"parameter custom_data entry {kv!r} is not key=value")

    def custom_data_dict(self) -> dict:
        out = {"sfc_recorder": "sfc_bags.recorder_node"}
        for kv in self.custom_data:
            k, v = kv.split("=", 1)
            out[k.strip()] = v
        return out


@dataclass
class ReplayConfig:
    """sfc_replay: which bag, which topics and window, at what pace."""

    bag: str = param("", "bag directory or .mcap file")
    rate: float = param(1.0, "time factor (1 = recorded pace, 10 = ten times faster, 0 = as fast as "
                             "possible)", lo=0.0, hi=1e6)
    topics: Tuple[str, ...] = param((), "topics to play ([''] = all)", ros_default=[""])
    start_offset_s: float = param(0.0, "skip messages earlier than bag start + this [s]")
    end_offset_s: float = param(-1.0, "stop after bag start + this [s] (< 0 = play to the end)")
    queue_depth: int = param(1000, "depth of every replay publisher", lo=1, hi=1_000_000)
    wait_for_subscribers_s: float = param(
        0.0, "wait up to this long until every publisher has a subscriber before playing [s]",
        lo=0.0, hi=3600.0)
    clock_from_log_time: bool = param(
        False, "if the bag has no /clock, publish /clock from the log time before each message")

    def __post_init__(self):
        self.topics = tuple(t for t in self.topics if t)
        _check(self)
        if not self.bag:
            raise ValueError("parameter bag is empty: give the bag directory to play")
