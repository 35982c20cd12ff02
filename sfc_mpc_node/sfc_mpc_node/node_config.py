"""The MPC node's own parameters (the MPC's are :class:`sfc_mpc_node.mpc.MpcConfig`'s fields).

No ROS import: the node declares both dataclasses with ``sfc_ros.params.declare_config``, and the
tests check sfc_bringup/config/mpc.yaml against them.
"""
from __future__ import annotations

from dataclasses import dataclass

from sfc_contract import paths
from sfc_contract.config import check_value, param, param_specs
from sfc_contract.controller import ControllerNodeConfig
from sfc_contract.narx import SAMPLE_TIME_S

from .surrogate.artifact import KINDS

W_CRYST_SOURCES = ("state", "feed")
#: longest force_failure reason [characters]
MAX_FORCE_FAILURE_CHARS = 240


@dataclass
class MpcNodeConfig(ControllerNodeConfig):
    """Which surrogate the node loads, where its w_cryst comes from, and the fault injection; the
    keys, the readiness and the waits of every controller node come from
    :class:`sfc_contract.controller.ControllerNodeConfig`."""

    model_kind: str = param("cqr", "surrogate kind", choices=KINDS)
    model_path: str = param("", "surrogate artifact JSON (empty: the shipped sfc_mpc_node/models/<model_kind>.json)")
    w_cryst_source: str = param("state", "w_cryst used: the NarxState's or the latest /sfc/plant/feed",
                                choices=W_CRYST_SOURCES)
    sample_time_s: float = param(SAMPLE_TIME_S, "the graph's sample time [s] (the scenario's): the artifact "
                                 "must have been trained at it", lo=1.0, hi=3600.0)
    force_failure: str = param("", "fault injection, set at start (read-only at run time like every parameter): "
                               "non-empty = every solve is treated as failed with this reason")

    def check(self) -> None:
        problems = [p for p in (check_value(s, getattr(self, s.name)) for s in param_specs(type(self))) if p]
        if len(self.force_failure) > MAX_FORCE_FAILURE_CHARS:      # it is copied into every fallback report
            problems.append(f"force_failure of {len(self.force_failure)} characters (at most "
                            f"{MAX_FORCE_FAILURE_CHARS})")
        if problems:
            raise ValueError("MpcNodeConfig: " + "; ".join(problems))

    def artifact_path(self) -> str:
        """The artifact to load: ``model_path``, else the shipped one of ``model_kind``."""
        return self.model_path or str(paths.model_path(self.model_kind))


def check_artifact(art, model_kind: str, sample_time_s: float, path: str) -> None:
    """The loaded artifact fits the node: its kind is ``model_kind`` and it was trained at the
    graph's sample time. ValueError naming the file and both values."""
    if art.kind != model_kind:
        raise ValueError(f"model_path {path} holds a {art.kind!r} artifact, model_kind is {model_kind!r}")
    if abs(float(art.sample_time_s) - float(sample_time_s)) > 1e-9:
        raise ValueError(f"model_path {path}: the surrogate was trained at a sample time of "
                         f"{float(art.sample_time_s):g} s, the graph runs at sample_time_s = "
                         f"{float(sample_time_s):g} s")
