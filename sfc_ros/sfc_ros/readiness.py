"""Subscribe a node's trigger input only once its outputs have their readers.

A volatile writer sends a sample only to the readers it has matched when the sample is written. On a
lossy link to another host, a reader's endpoint announcement can take seconds to get through (Fast
DDS repairs endpoint discovery at a 1 s heartbeat, and at 30 % loss each repair round trip succeeds
about one time in three). A recorder on the plant's host then misses the first NARX states or
setpoints of host B's nodes although it had subscribed before step 0: the plant sees the recorder's
subscription in its own graph, but not whether host B's writers matched it.

So a node with outputs that listeners must see from the first step (the estimator's NARX state, the
MPC's setpoint and diagnostics) waits for its writers' matched readers before it subscribes to what
triggers it. The readiness is transitive: the MPC subscribes to the state once its setpoint and
diagnostics writers have the plant's and the listeners' readers; the estimator, whose state writer
counts the MPC's reader among its readers, subscribes to the outlet after that; and the plant's
start-up gate waits for the estimator on the outlet (docs/deployment.md). Where the readers do not
come within the timeout, the node subscribes anyway and says which readers were missing.
"""
from __future__ import annotations

import time
from typing import Callable, Sequence, Tuple

#: how often the matched readers are counted [s]
POLL_S = 0.05


def missing_readers(wanted: Sequence[Tuple[str, int, int]]) -> list:
    """'topic: n of m readers' for each (topic, matched, wanted) short of what it wants."""
    return [f"{topic}: {have} of {want} readers" for topic, have, want in wanted if have < want]


class WhenMatched:
    """Call ``then()`` once every (topic, publisher, count) of ``outputs`` has ``count`` matched readers,
    or after ``timeout_s`` (with a warning naming what was missing); at once when nothing is wanted.
    Polls on a timer of ``node`` on ``clock``, by default a steady clock (a sim-time node has no
    time before the plant's first /clock, which comes only after this wait)."""

    def __init__(self, node, outputs, timeout_s: float, then: Callable[[], None], clock=None):
        self.node, self.then, self.timeout_s = node, then, float(timeout_s)
        self.outputs = [(t, p, int(n)) for t, p, n in outputs if int(n) > 0]
        self.t0 = time.monotonic()
        self.done = False
        self.timer = None
        if not self.outputs:
            self._finish([])
            return
        if clock is None:
            from rclpy.clock import Clock, ClockType

            clock = Clock(clock_type=ClockType.STEADY_TIME)
        self.timer = node.create_timer(POLL_S, self._tick, clock=clock)

    def _tick(self) -> None:
        if self.done:
            return
        missing = missing_readers([(t, p.get_subscription_count(), n) for t, p, n in self.outputs])
        if missing and time.monotonic() - self.t0 < self.timeout_s:
            return
        self._finish(missing)

    def _finish(self, missing: list) -> None:
        self.done = True
        if self.timer is not None:
            self.timer.cancel()
        log = self.node.get_logger()
        if missing:
            log.warn(f"inputs subscribed after {self.timeout_s:g} s without all the readers of its outputs: "
                     + "; ".join(missing))
        elif self.outputs:
            log.info(f"outputs matched their readers after {time.monotonic() - self.t0:.2f} s: "
                     + ", ".join(f"{t} {n}" for t, _, n in self.outputs) + "; subscribing the inputs")
        self.then()
