"""Plain-Python multi-stage NARX MPC (no ROS, no torch).

    from sfc_contract.narx import NarxState
    from sfc_contract.paths import model_path
    from sfc_mpc_node.mpc import MpcConfig, MpcController, build_mpc
    from sfc_mpc_node.surrogate import load_artifact
    mpc = build_mpc(load_artifact(model_path("cqr")), MpcConfig())   # solver "sqp" (default)
    ctrl = MpcController(mpc)
    decision = ctrl.step(NarxState(y_history, u_history, w_cryst, step=k))   # never out of bounds

Two solvers of one NLP: sqp.py, the condensed SQP written for this problem (the default, with
compiled kernels in sqp_kernels.py and the dual active-set QP of qp.py), and problem.py, the full
NLP in CasADi for Ipopt (the reference, and the SQP's fallback).  config.py has every weight and
option, open_loop.py the open-loop controller (solved once, applied blindly).
"""
import warnings

from .config import MpcConfig
from .controller import SOURCE_FALLBACK, SOURCE_MPC, Decision, MpcController
from .open_loop import OpenLoopController
from .problem import DEFAULT_OUTPUT_SCALE, MultiStageMpc, Solution
from .sqp import SOLVER_IPOPT, SOLVER_SQP, SqpMpc, Unsupported

__all__ = ["MpcConfig", "MultiStageMpc", "SqpMpc", "Solution", "MpcController", "Decision", "SOURCE_MPC",
           "SOURCE_FALLBACK", "DEFAULT_OUTPUT_SCALE", "OpenLoopController", "build_mpc", "SOLVER_SQP",
           "SOLVER_IPOPT"]


def build_mpc(artifact, config=None):
    """The controller's NLP for ``config.solver``: :class:`SqpMpc` for "sqp" (the default), else
    :class:`MultiStageMpc` (CasADi: ipopt, sqpmethod, fatrop).  An artifact whose networks the
    condensed SQP does not cover (more than one hidden layer) is solved by Ipopt, with a warning."""
    cfg = config if config is not None else MpcConfig()
    if cfg.solver == SOLVER_SQP:
        try:
            return SqpMpc.from_artifact(artifact, cfg)
        except Unsupported as exc:
            warnings.warn(f"{exc}; solving with Ipopt", RuntimeWarning, stacklevel=2)
    return MultiStageMpc.from_artifact(artifact, cfg)
