"""The faults this host applies to a run itself: ``sfc run --kill ROLE:STEP`` (``Fault`` with
action ``kill_node``): the node of that role SIGKILLed when the plant publishes its sample of step
STEP (counted from 0 with the warm-up), seen by a :class:`~sfc_experiments.steps.StepWatch`.

What comes next is the role's restart policy (sfc_contract.graph.RESTART_POLICIES): the MPC and
the estimator come back and the run goes on (the verdict names the restart and what it cost); a
node without one ends the run as any other death does. A kill the run ended before is an item of
the verdict (``unfinished_faults``), as for the faults across two hosts.
"""
from __future__ import annotations

import signal
import threading
from typing import Optional, Sequence, Tuple

from .request import Fault
from .steps import StepWatch


class LocalFaults:
    """The ``kill_node`` faults of a run on its graph (sfc_ros.launcher.Graph)."""

    def __init__(self, faults: Sequence[Fault], domain_id: int):
        self.faults = tuple(f for f in faults if f.action == "kill_node")
        self.done = [False] * len(self.faults)
        self.graph = None
        self._lock = threading.Lock()
        self._over = False
        self.lines: list = []
        self.watch: Optional[StepWatch] = StepWatch(domain_id, on_step=self._on_step) if self.faults else None

    def attach(self, graph) -> None:
        """The graph whose nodes are killed (before the plant starts)."""
        with self._lock:
            self.graph = graph

    def _on_step(self, step: int) -> None:
        with self._lock:
            if self._over or self.graph is None:
                return
            for i, fault in enumerate(self.faults):
                if not self.done[i] and step >= fault.at_step:
                    node = self.graph.node(fault.role)
                    node.send_signal(signal.SIGKILL)
                    self.done[i] = True
                    self.lines.append(f"{fault.option}: {fault.role} (pid {node.pid}) SIGKILLed at step {step}")
                    print(f"  fault: {self.lines[-1]}", flush=True)

    def unfinished(self) -> Tuple[str, ...]:
        """The run is over: the kills it ended before."""
        with self._lock:
            self._over = True
            seen = self.watch.step if self.watch is not None else -1
            trouble = self.watch.trouble() if self.watch is not None else ""
            why = f" ({trouble})" if trouble else ""
            return tuple(f"{f.option}: {f.role} never killed: the run ended at step {seen}, before step "
                         f"{f.at_step}{why}" for f, done in zip(self.faults, self.done) if not done)

    def close(self) -> None:
        with self._lock:
            self._over = True
        if self.watch is not None:
            self.watch.close()
            self.watch = None
