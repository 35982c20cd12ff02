"""The open-loop node's own parameters (its MPC's are :class:`sfc_mpc_node.mpc.MpcConfig`'s fields,
as for mpc_node).

No ROS import: open_loop_node declares both dataclasses with ``sfc_ros.params.declare_config``, and
the tests check sfc_bringup/config/open_loop.yaml against them.
"""
from __future__ import annotations

from dataclasses import dataclass

from sfc_contract import paths
from sfc_contract.config import check_value, param, param_specs
from sfc_contract.controller import ControllerNodeConfig
from sfc_contract.narx import SAMPLE_TIME_S

from .node_config import W_CRYST_SOURCES
from .surrogate.artifact import KINDS

#: the longest plan (the MpcConfig horizon's upper end)
MAX_PLAN_STEPS = 200


@dataclass
class OpenLoopNodeConfig(ControllerNodeConfig):
    """Which surrogate the open-loop planner uses, how long its plan is, where w_cryst comes from
    (and every controller node's keys and waits: sfc_contract.controller.ControllerNodeConfig)."""

    model_kind: str = param("nn", "surrogate kind (the paper's open loop: nn)", choices=KINDS)
    model_path: str = param("", "surrogate artifact JSON (empty: the shipped sfc_mpc_node/models/<model_kind>.json)")
    w_cryst_source: str = param("state", "w_cryst the plan holds: the NarxState's or the latest /sfc/plant/feed",
                                choices=W_CRYST_SOURCES)
    sample_time_s: float = param(SAMPLE_TIME_S, "the graph's sample time [s] (the scenario's): the artifact "
                                 "must have been trained at it", lo=1.0, hi=3600.0)
    plan_steps: int = param(80, "plan length = the horizon of the one solve [samples]: the run's control steps "
                            "(sfc run sets the scenario's)", lo=1, hi=MAX_PLAN_STEPS)
    plan_deadline_s: float = param(120.0, "wall-clock limit of the one planning solve [s] (replaces deadline_s; "
                                   "the plant's lockstep timeout must be longer)", lo=1e-3, hi=3600.0)

    def check(self) -> None:
        problems = [p for p in (check_value(s, getattr(self, s.name)) for s in param_specs(type(self))) if p]
        if problems:
            raise ValueError("OpenLoopNodeConfig: " + "; ".join(problems))

    def artifact_path(self) -> str:
        """The artifact to load: ``model_path``, else the shipped one of ``model_kind``."""
        return self.model_path or str(paths.model_path(self.model_kind))
