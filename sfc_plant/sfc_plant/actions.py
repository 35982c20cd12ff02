"""What passes between the plant node and its ROS-free logic, without ROS: the received setpoint
(:class:`Setpoint`, an event's argument) and the actions the logic asks the node to carry out
(publish, log, start or reset a timer, exit).

:class:`sfc_plant.lockstep.PlantLoop` returns them in order from each event, and the command
authority's decisions (:mod:`sfc_plant.command_authority`) produce the refusals, the authority
reports and their log lines among them. ``sfc_plant.lockstep`` exports every name of this module,
so the node needs only that one.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from sfc_plant.plant_core import Feed, Flows


@dataclass(frozen=True)
class Setpoint:
    """The fields of a received FlowSetpoint (stamp in seconds; 0 = not set)."""

    q_pm_m3s: float
    q_air_m3s: float
    q_tm_m3s: float
    source: str
    step: int
    stamp_s: float
    controller_id: str = ""          # the signer ('' = unsigned)
    sequence: int = 0                # the signer's sequence number
    auth_tag: bytes = b""            # HMAC-SHA256 (sfc_contract.authority), b"" = none
    stamp_ns: Optional[int] = None   # the exact stamp [ns] the tag covers (None: from stamp_s)


@dataclass(frozen=True)
class PublishClock:
    """Publish /clock at t_s."""

    t_s: float


@dataclass(frozen=True)
class PublishSample:
    """Publish step k: feed, outlet, PSD, then the step status on /diagnostics."""

    step: int
    t_s: float
    feed: Feed
    y: np.ndarray                   # outputs in OUTPUT_NAMES order (noise included)
    particle_count: int
    psd_edges_m: np.ndarray
    psd_counts: np.ndarray
    warn: bool
    message: str
    diagnostics: Tuple[Tuple[str, str], ...]


@dataclass(frozen=True)
class PublishApplied:
    """Publish the flows applied during [t_k, t_k+1) (step k, stamp t_k), before advancing."""

    step: int
    t_s: float
    flows: Flows
    held: bool = False              # the previous setpoint is held for this step (flows.source is its)
    hold_reason: str = ""


@dataclass(frozen=True)
class RefuseSetpoint:
    """A setpoint was refused (counted per category; the node publishes nothing per refusal: the
    counts go out with the next :class:`PublishAuthority`)."""

    setpoint: Setpoint
    reason: str
    category: str = ""


@dataclass(frozen=True)
class PublishAuthority:
    """The command authority report of a period on /diagnostics (stamp t_s: the plant's time)."""

    t_s: float
    level: str                      # "ok" | "warn" | "error" (the alarm)
    message: str
    diagnostics: Tuple[Tuple[str, str], ...]


@dataclass(frozen=True)
class Log:
    level: str                      # "info" | "warn"
    text: str
    throttled: str = ""             # a repeating report ("refusals", "publishers"): the node
                                    # rate-limits each kind once more ('' = a one-off line)


@dataclass(frozen=True)
class StartTimers:
    """Step 0 is out: stop the startup timer, start the step timers (None = not wanted)."""

    timeout_s: Optional[float] = None
    realtime_period_s: Optional[float] = None
    clock_period_s: Optional[float] = None


@dataclass(frozen=True)
class RestartTimeout:
    """Lockstep: a new wait began, restart the timeout timer."""


@dataclass(frozen=True)
class Finish:
    """max_steps reached: stop the step timers, call on_linger_done after linger_s."""

    linger_s: float


@dataclass(frozen=True)
class Exit:
    """The linger is over: stop the linger timer, the node may exit."""
