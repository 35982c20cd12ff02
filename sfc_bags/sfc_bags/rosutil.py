"""Small rclpy helpers shared by the recorder and the replay node (imports rclpy)."""
from __future__ import annotations

import importlib

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

from .msgdefs import split_type
from .writer import INFINITE_NS, INFINITE_S, qos_dict


def import_msg_type(type_name: str):
    """'pkg/msg/Type' -> the generated Python message class (clear error if not installed)."""
    pkg, ns, name = split_type(type_name)
    try:
        module = importlib.import_module(f"{pkg}.{ns}")
        return getattr(module, name)
    except (ImportError, AttributeError) as exc:
        raise LookupError(f"message type {type_name} is not importable ({exc}); "
                          "is its package built and sourced?") from None


def _ns(d) -> int:
    return int(d.nanoseconds) if d is not None else 0


def _enum_name(value) -> str:
    return value.name.lower() if value is not None else "unknown"


def qos_to_dict(q: QoSProfile) -> dict:
    """An rclpy QoSProfile (e.g. from get_publishers_info_by_topic) in rosbag2 v9 form."""
    return qos_dict(history=_enum_name(q.history), depth=int(q.depth),
                    reliability=_enum_name(q.reliability), durability=_enum_name(q.durability),
                    deadline_ns=_ns(q.deadline), lifespan_ns=_ns(q.lifespan),
                    liveliness=_enum_name(q.liveliness),
                    liveliness_lease_duration_ns=_ns(q.liveliness_lease_duration),
                    avoid_ros_namespace_conventions=q.avoid_ros_namespace_conventions)


def _dur(d: dict | None) -> Duration:
    if not d:
        return Duration()
    if int(d.get("sec", 0)) >= INFINITE_S and int(d.get("nsec", 0)) >= INFINITE_NS:
        return Duration()  # "infinite" == rmw default (unset)
    return Duration(seconds=int(d.get("sec", 0)), nanoseconds=int(d.get("nsec", 0)))


def _policy(enum, value, default):
    if isinstance(value, int):
        try:
            return enum(value)
        except ValueError:
            return default
    try:
        v = enum[str(value).upper()]
    except KeyError:
        return default
    return default if v.name in ("UNKNOWN", "SYSTEM_DEFAULT") else v


def dict_to_qos(d: dict, depth: int | None = None) -> QoSProfile:
    """A recorded offered-QoS dict -> rclpy QoSProfile for a replay publisher."""
    rel = _policy(ReliabilityPolicy, d.get("reliability"), ReliabilityPolicy.RELIABLE)
    dur = _policy(DurabilityPolicy, d.get("durability"), DurabilityPolicy.VOLATILE)
    live = _policy(LivelinessPolicy, d.get("liveliness"), LivelinessPolicy.AUTOMATIC)
    dep = depth if depth is not None else max(int(d.get("depth", 0) or 0), 10)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=dep, reliability=rel, durability=dur,
                      deadline=_dur(d.get("deadline")), lifespan=_dur(d.get("lifespan")),
                      liveliness=live,
                      liveliness_lease_duration=_dur(d.get("liveliness_lease_duration")))


def subscription_qos(publisher_qos: list[QoSProfile], depth: int, keep_all: bool = False) -> QoSProfile:
    """QoS a recorder subscription needs to match every publisher (rosbag2's adaptation):
    reliable only if all publishers are reliable, transient local only if all are; with
    ``keep_all`` (the recorder) reliable ones keep all samples, else the last ``depth``."""
    reliable = bool(publisher_qos) and all(q.reliability == ReliabilityPolicy.RELIABLE
                                           for q in publisher_qos)
    transient = bool(publisher_qos) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                            for q in publisher_qos)
    # a reliable reader keeps all: with keep-last, a flood from a foreign writer (issue 18: a rogue
    # named like the controller, 2000 msg/s, the recorder stalled 2 s) evicted the controller's sample
    # from the shared history before the recorder took it; keep-all never evicts (a full reader makes
    # the writers resend). Best effort cannot be resent anyway: it keeps the last ``depth``.
    return QoSProfile(history=HistoryPolicy.KEEP_ALL if reliable and keep_all else HistoryPolicy.KEEP_LAST,
                      depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)
