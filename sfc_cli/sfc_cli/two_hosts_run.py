"""``sfc run --two-hosts``: its options, its faults scheduled at plant steps, and the run's network.

A run across two hosts (:class:`sfc_cli.two_hosts.TwoHosts`: the plant and the recorder on host
A, the estimator and the controller on host B) can be given faults across the link:

* ``--loss P``: P % of the packets dropped both ways, from the start;
* ``--link-down STEP:DURATION_S``: the link down when the plant publishes its sample of step STEP,
  up again DURATION_S wall seconds later;
* ``--kill-side SIDE:STEP``: every process of side ``a`` (plant, recorder) or ``b`` (estimator,
  controller) SIGKILLed at the plant's step STEP.

Steps are the plant's, counted from 0 with the warm-up (steps 0 .. warm-up + control steps - 1), so a
fault happens at the same point of the experiment however fast the machine solves: the older
schedule in wall seconds after the plant's step 0 (``--link-down 5:20`` meant 5 s) ended, on a
quiet machine, a run before the link came back, and said nothing. That form stays, written with
its unit: ``--link-down 5s:20``, ``--kill-side b:5s``.

A fault that cannot happen is an error: at or after the run's last step it is refused before any
node starts (exit 2, :func:`sfc_experiments.api.check_faults`); one the run ended before it had
happened in full -- the link never went down or was still down, the side never killed -- is an
item of the run's verdict (exit 3, ``Verdict.unfinished_faults``), which ``sfc run`` prints.

Which step the plant is at: a watcher process on host A (:class:`StepWatch`, the node
``sfc_fault_watch`` in host A's namespace, beside the plant) subscribes to ``/sfc/plant/outlet``
and reports each sample's step, and a fault is applied as soon as its step comes (from the
watcher's reader thread; the plant's answer to that step may still cross the link first). The
plant's start-up does not wait for the watcher (it waits for its named subscribers only), and a
sample it missed is made up by the next one (a fault falls due at the first step seen at or after
its own).
"""
from __future__ import annotations

import os
import threading
import time
from typing import Callable, Optional, Sequence, Tuple

from sfc_cli.two_hosts import DISCOVERY, PROFILE_FILE, SIDE_NAMES, TwoHosts
from sfc_contract import argtypes
from sfc_experiments import steps
from sfc_experiments.request import Fault

WATCH_NODE = steps.WATCH_NODE
LINK_DOWN_FORM = ("STEP:DURATION_S (the link down when the plant publishes step STEP, counted from 0 with the "
                  "warm-up, for DURATION_S wall seconds) or AT_Ss:DURATION_S (AT_S wall seconds after the "
                  "plant's step 0)")
KILL_SIDE_FORM = ("a:STEP or b:STEP (SIGKILL side a, plant and recorder, or b, estimator and controller, when "
                  "the plant publishes step STEP), or SIDE:AT_Ss (AT_S wall seconds after the plant's step 0)")


def _at(text: str) -> Tuple[Optional[int], Optional[float]]:
    """(step, None) for 'STEP', (None, seconds) for 'SECONDSs'; ValueError otherwise."""
    t = text.strip().lower()
    if t.endswith("s"):
        seconds = float(t[:-1])
        if not 0.0 <= seconds < float("inf"):
            raise ValueError(t)
        return None, seconds
    if not t.isdigit():
        raise ValueError(t)
    return int(t), None


def parse_faults(link_down: str = "", kill_side: str = "") -> Tuple[Fault, ...]:
    """The faults of ``--link-down`` and ``--kill-side`` ('' = none); ValueError naming the option
    and the forms it takes."""
    faults = []
    if link_down:
        option = f"--link-down {link_down}"
        try:
            at, duration = link_down.split(":")
            step, seconds = _at(at)
            duration_s = float(duration.strip().lower().removesuffix("s"))
        except ValueError:
            raise ValueError(f"{option}: {LINK_DOWN_FORM}") from None
        if not 0.0 < duration_s < float("inf"):
            raise ValueError(f"{option}: DURATION_S > 0 wall seconds")
        faults.append(Fault("link_down", option, at_step=step, at_s=seconds, duration_s=duration_s))
    if kill_side:
        option = f"--kill-side {kill_side}"
        side, _, at = kill_side.partition(":")
        try:
            step, seconds = _at(at)
        except ValueError:
            raise ValueError(f"{option}: {KILL_SIDE_FORM}") from None
        if side.strip().lower() not in ("a", "b"):
            raise ValueError(f"{option}: {KILL_SIDE_FORM}")
        faults.append(Fault("kill_side", option, at_step=step, at_s=seconds, side=side.strip().lower()))
    return tuple(faults)


# ------------------------------------------------------------------------------ the plant's step
class StepWatch(steps.StepWatch):
    """The plant's latest step as host A sees it (sfc_experiments.steps.StepWatch run in host A's
    namespace, beside the plant)."""

    def __init__(self, hosts: TwoHosts, domain_id: int, on_step: Optional[Callable[[int], None]] = None):
        env = dict(os.environ, **hosts.env("a"))
        env.pop("ROS_LOCALHOST_ONLY", None)
        super().__init__(domain_id, on_step, env=env, prefix=("ip", "netns", "exec", hosts.ns["a"]))

    def trouble(self) -> str:
        said = super().trouble()
        return said.replace("the step watcher", "the step watcher on host A", 1)


# ------------------------------------------------------------------------------ applying them
class FaultPlan:
    """The loss from the start and the request's faults, each applied when the plant reaches its
    step (or its wall seconds after the plant's step 0); :meth:`unfinished` says which did not
    happen in full."""

    def __init__(self, loss_pct: float = 0.0, faults: Sequence[Fault] = ()):
        self.loss_pct = float(loss_pct)
        self.faults = tuple(faults)
        self._state = {i: "pending" for i in range(len(self.faults))}   # pending -> down -> done
        self._down_at: dict = {}                    # fault index -> monotonic time the link went down
        self._step0_at: Optional[float] = None      # the plant's 'step 0 at t=' line seen
        self.last_step = -1

    def start(self, hosts: TwoHosts) -> None:
        if self.loss_pct:
            hosts.set_loss(self.loss_pct)

    def _when(self) -> str:
        since = "" if self._step0_at is None else f" ({time.monotonic() - self._step0_at:.1f} s after step 0)"
        return f"at step {self.last_step}{since}"

    def _due(self, fault: Fault) -> bool:
        if fault.at_step is not None:
            return self.last_step >= fault.at_step
        return self._step0_at is not None and time.monotonic() - self._step0_at >= fault.at_s

    def tick(self, hosts: TwoHosts, step: int = -1, plant=None) -> None:
        """Apply what is due: ``step`` is the plant's latest step (StepWatch), ``plant`` its node
        process (its 'step 0 at t=' log line starts the wall-seconds schedule)."""
        self.last_step = max(self.last_step, int(step))
        if self._step0_at is None and plant is not None and "step 0 at t=" in plant.output():
            self._step0_at = time.monotonic()
        for i, fault in enumerate(self.faults):
            state = self._state[i]
            if state == "pending" and self._due(fault):
                if fault.action == "kill_side":
                    pids = hosts.kill_side(fault.side)
                    self._state[i] = "done"
                    print(f"  two hosts: killed {SIDE_NAMES[fault.side]} {self._when()}: {len(pids)} processes",
                          flush=True)
                else:
                    hosts.link(False)
                    self._state[i], self._down_at[i] = "down", time.monotonic()
                    print(f"  two hosts: link down {self._when()} for {fault.duration_s:g} s", flush=True)
            elif state == "down" and time.monotonic() - self._down_at[i] >= fault.duration_s:
                hosts.link(True)
                self._state[i] = "done"
                print(f"  two hosts: link up again {self._when()}", flush=True)

    def unfinished(self, trouble: str = "") -> Tuple[str, ...]:
        """One line per fault that did not happen in full (the run is over); ``trouble``: why the
        steps stopped coming, if they did."""
        out = []
        where = f"at step {self.last_step}" if self.last_step >= 0 else "before host A saw a step"
        why = f" ({trouble})" if trouble else ""
        for i, fault in enumerate(self.faults):
            state = self._state[i]
            due = f"step {fault.at_step}" if fault.at_step is not None else f"{fault.at_s:g} s after step 0"
            if state == "pending" and fault.action == "kill_side":
                out.append(f"{fault.option}: {SIDE_NAMES[fault.side]} never killed: the run ended {where}, "
                           f"before {due}{why}")
            elif state == "pending":
                out.append(f"{fault.option}: the link never went down: the run ended {where}, before {due}{why}")
            elif state == "down":
                out.append(f"{fault.option}: the link was still down when the run ended {where}, "
                           f"{time.monotonic() - self._down_at[i]:.1f} s into its {fault.duration_s:g} s{why}")
        return tuple(out)


class TwoHostNetwork:
    """``--two-hosts`` as the API's network (sfc_experiments.request.Network), opened by
    ``RunRequest.network(request)``: the nodes in two network namespaces, the request's faults
    applied as the plant reaches their steps."""

    def __init__(self, request, loss_pct: float = 0.0, profile: Optional[str] = None, discovery: str = "subnet"):
        self.hosts = TwoHosts(profile=profile, discovery=discovery)
        self.plan = FaultPlan(loss_pct, request.faults)
        self.watch: Optional[StepWatch] = None
        self._lock = threading.Lock()       # the plan is ticked by the run's loop and the watcher's thread
        self._over = False
        self._failed: Optional[Exception] = None
        try:
            self.plan.start(self.hosts)
            if self.plan.faults:            # the steps: when a fault is due, and where the run was
                self.watch = StepWatch(self.hosts, request.domain_id, on_step=self._on_step)
        except BaseException:
            self.close()
            raise

    def placement(self, role: str) -> dict:
        return self.hosts.placement(role)

    def remote(self, node) -> bool:
        return self.hosts.remote(node)

    def _on_step(self, step: int) -> None:
        with self._lock:
            if not self._over and self._failed is None:
                try:
                    self.plan.tick(self.hosts, step)
                except Exception as exc:        # raised again in the run's loop (tick)
                    self._failed = exc

    def tick(self, end_node) -> None:
        with self._lock:
            if self._failed is not None:
                raise self._failed
            if not self._over:
                self.plan.tick(self.hosts, self.watch.step if self.watch is not None else -1, end_node)

    def unfinished(self) -> Tuple[str, ...]:
        """The run is over: nothing more is applied; the faults it did not complete."""
        with self._lock:
            self._over = True
            trouble = self.watch.trouble() if self.watch is not None else ""
            if self.watch is not None:
                self.plan.last_step = max(self.plan.last_step, self.watch.step)
            return self.plan.unfinished(trouble)

    def close(self) -> None:
        with self._lock:
            self._over = True
        if self.watch is not None:
            self.watch.close()
            self.watch = None
        self.hosts.close()


def add_arguments(parser) -> None:
    """``sfc run``'s two-host options."""
    parser.add_argument("--two-hosts", action="store_true",
                        help="plant + recorder in one network namespace, estimator + controller in another, "
                             "joined by a veth pair; DDS over UDP only (needs root; docs/deployment.md)")
    parser.add_argument("--loss", type=argtypes.float_in(0.0, 100.0), default=0.0,
                        help="with --two-hosts: drop this %% of the packets both ways across the link")
    parser.add_argument("--link-down", default="", metavar="STEP:DURATION_S",
                        help="with --two-hosts: take the link down when the plant publishes step STEP (counted "
                             "from 0 with the warm-up), for DURATION_S wall seconds (AT_Ss:DURATION_S: AT_S wall "
                             "seconds after the plant's step 0); a fault the run ends before is an error")
    parser.add_argument("--kill-side", default="", metavar="SIDE:STEP",
                        help="with --two-hosts: SIGKILL every process of side a (plant, recorder) or b "
                             "(estimator, controller) when the plant publishes step STEP (SIDE:AT_Ss: AT_S wall "
                             "seconds after the plant's step 0)")
    parser.add_argument("--discovery", choices=DISCOVERY, default="subnet",
                        help="with --two-hosts: subnet (multicast announcements on the link) or static "
                             "(ROS_STATIC_PEERS: unicast to the other side's address only)")
    parser.add_argument("--dds-profile", default=None,
                        help="with --two-hosts: Fast DDS XML profile for both sides (default "
                             f"sfc_bringup/config/{PROFILE_FILE}; '' = Fast DDS's defaults)")
