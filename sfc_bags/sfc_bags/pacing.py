"""When a replay sends each message, without ROS: the recorded log times divided by the rate.

:func:`paced` hands the messages on in their order, each no earlier than the first one's wall time
plus its recorded offset from the first divided by ``rate`` (``rate`` 0: at once). The wall clock
and the sleep are injected, so the tests check the schedule with a fake clock; a loaded machine
only delays a message, never sends it early.
"""
from __future__ import annotations

import time
from typing import Callable, Iterable, Iterator, TypeVar

M = TypeVar("M")

#: the longest single sleep [s], so that a stop is noticed between two sleeps
MAX_SLEEP_S = 0.1


def due_s(log_time_ns: int, first_log_time_ns: int, rate: float) -> float:
    """Seconds after the first message at which a message logged at ``log_time_ns`` is due."""
    return (log_time_ns - first_log_time_ns) / 1e9 / rate


def paced(messages: Iterable[M], rate: float, clock: Callable[[], float] = time.monotonic,
          sleep: Callable[[float], None] = time.sleep) -> Iterator[M]:
    """``messages`` (each with ``log_time_ns``, in log-time order), each yielded once it is due."""
    t_wall0 = clock()
    t_log0 = None
    for m in messages:
        if t_log0 is None:
            t_log0 = m.log_time_ns
        if rate > 0:
            target = t_wall0 + due_s(m.log_time_ns, t_log0, rate)
            while (d := target - clock()) > 0:
                sleep(min(d, MAX_SLEEP_S))
        yield m
