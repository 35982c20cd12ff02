"""The topic contract with its QoS: names from sfc_contract.topics, profiles here (rclpy).

docs/architecture.md ("Topics") is the prose version. Every profile keeps the last `depth` samples
and is reliable; `latched` profiles are transient local (late joiners get the current value: feed,
setpoints), `volatile` ones are not (samples, states, diagnostics).
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from sfc_contract.topics import (  # noqa: F401
    ALL,
    APPLIED_SETPOINT,
    CLOCK,
    DIAGNOSTICS,
    FEED,
    MPC_DIAGNOSTICS,
    NARX_STATE,
    OUTLET,
    PSD,
    SETPOINT,
)

#: history depth of the graph's volatile sample publishers (outlet, PSD, clock, NARX state, MPC
#: diagnostics): a reliable writer can resend only what its history still holds, so a subscriber
#: stalled by load (the recorder under a setpoint flood on a busy machine, ~0.3 s seen) recovers up
#: to this many samples instead of losing them. The subscriptions keep their own depths.
PUBLISH_DEPTH = 1000
#: the same for the transient-local publishers (feed, setpoint, applied setpoint), smaller: a reader
#: matched anew (after a stall longer than the DDS lease, 20 s) is sent the writer's whole history
LATCHED_PUBLISH_DEPTH = 100


def diagnostics_qos() -> QoSProfile:
    """/diagnostics of the graph's nodes: transient local, keep last 100, so that a restarted
    recorder gets from every writer's history what it missed (the recorder subscribes transient
    local only when every publisher offers it)."""
    return latched(100)


def volatile(depth: int = 10) -> QoSProfile:
    """Reliable, volatile, keep last `depth`."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def latched(depth: int = 10) -> QoSProfile:
    """Reliable, transient local, keep last `depth`."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def latched_keep_all() -> QoSProfile:
    """Reliable, transient local, keep all: a reader that never evicts a sample to make room for
    another (when its history is full, reliable writers resend later). The plant's /sfc/setpoint
    subscription: a flood from other writers must not push out the controller's answer."""
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def volatile_keep_all() -> QoSProfile:
    """Reliable, volatile, keep all: a consumer's subscription to a sample topic (the estimator's
    outlet, the MPC's NARX state) that a flood of forged samples from another writer must not evict
    the producer's sample from (they are refused after verification; the genuine one is delayed at
    worst, never lost)."""
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
