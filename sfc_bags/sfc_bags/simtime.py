"""Log times in simulation time (no ROS import): what ``ros2 bag record --use-sim-time`` does.

With ``use_sim_time`` the recorder writes every message with the log time of the latest ``/clock``
the middleware delivered before it (the plant owns ``/clock``: the time of its sample, advanced
50 s a step), so a bag plays in the plant's time, as the live view shows it (the Foxglove bridge
stamps with ``/clock`` too). :class:`SimLogTime` decides the log time of each message from the
receive timestamps (the middleware's arrival order, not the executor's), so a /clock taken after
a message that arrived after it still counts as earlier. Messages before the first /clock (the
nodes' start-up) wait in a bounded buffer and get the first /clock's time: the bag starts with
the run.
"""
from __future__ import annotations

import bisect
import struct
from collections import deque

_CLOCK_LE = struct.Struct("<iI")
_CLOCK_BE = struct.Struct(">iI")


def clock_ns(cdr: bytes) -> int:
    """Nanoseconds of a CDR-serialized rosgraph_msgs/msg/Clock (4-byte encapsulation header, then
    int32 sec, uint32 nanosec); ValueError on a short or non-CDR buffer."""
    if len(cdr) < 12 or cdr[0] != 0 or cdr[1] not in (0, 1):
        raise ValueError(f"not a serialized rosgraph_msgs/msg/Clock ({len(cdr)} bytes)")
    sec, nsec = (_CLOCK_LE if cdr[1] == 1 else _CLOCK_BE).unpack_from(cdr, 4)
    return sec * 1_000_000_000 + nsec


class SimLogTime:
    """Log time = the latest /clock received at or before a message.

    ``clock(recv_ns, sim_ns)`` for each /clock, ``time_of(recv_ns)`` for every other message:
    the sim time, or None before the first /clock (the caller keeps the message in
    :meth:`hold`; :meth:`release` hands them back with the first /clock's time)."""

    def __init__(self, history: int = 256, max_held: int = 100_000):
        self._recv: deque = deque(maxlen=history)     # receive times of the recent /clock, rising
        self._sim: deque = deque(maxlen=history)
        self.held: list = []
        self.max_held = max_held

    @property
    def started(self) -> bool:
        return bool(self._sim)

    def clock(self, recv_ns: int, sim_ns: int) -> None:
        if self._recv and recv_ns < self._recv[-1]:   # out of order: keep the list sorted
            recv_ns = self._recv[-1]
        self._recv.append(recv_ns)
        self._sim.append(sim_ns)

    def time_of(self, recv_ns: int):
        """The sim time of a message received at ``recv_ns`` (wall ns), None before any /clock."""
        if not self._sim:
            return None
        i = bisect.bisect_right(self._recv, recv_ns)
        # a message received before the oldest /clock kept still gets that one (never None)
        return self._sim[max(i - 1, 0)]

    def hold(self, item) -> bool:
        """Keep a message until the first /clock; False when the buffer is full (the caller then
        writes it with log time 0: before the run)."""
        if len(self.held) >= self.max_held:
            return False
        self.held.append(item)
        return True

    def release(self) -> list:
        out, self.held = self.held, []
        return out
