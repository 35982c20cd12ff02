"""The scenario tree: which surrogate model predicts each (branch, step) of the multi-stage MPC.

Robust horizon 1: the first step is predicted per branch with the branch model (CQR: upper + Q,
median, lower - Q; BLL: mu + m sigma, mu, mu - m sigma; NN or robust horizon 0: one branch, the
mean), later steps with the nominal model (``branch_continuation="nominal"``: each branch runs the
mean / median model from its own NARX history) or with the branch model (``"branch"``).

Uncertainty enters the branches only through ``uncertain_outputs`` (default: d90, the constrained
state -- the paper branches on "the important states subject to constraints"; the other outputs
follow the nominal model; ``"all"`` uses the full upper / lower prediction).

Every model is LIFTED: the first affine map of each of its nets, h = A x + c
(``surrogate.casadi_builder.lifted_first_layer``), is separated from the rest
(``surrogate.casadi_builder.heads``), so that the transcription can make h a variable (lifted
shooting) or assemble exact derivatives from the structure (structured derivatives).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Tuple

import casadi as ca
import numpy as np

from sfc_contract.narx import N_Y, OUTPUT_NAMES

from ..surrogate.artifact import KINDS
from ..surrogate.casadi_builder import heads, lifted_first_layer
from .config import MpcConfig


@dataclass(frozen=True, eq=False)
class Lift:
    """First affine map of one net on the unscaled regressor: h = A x + c."""

    A: np.ndarray
    c: np.ndarray

    @property
    def size(self) -> int:
        return self.A.shape[0]

    def __call__(self, reg):
        return ca.mtimes(ca.DM(self.A), reg) + ca.DM(self.c)


@dataclass(frozen=True, eq=False)
class ModelSpec:
    """One model used at one or more (branch, step): the nets whose first-layer pre-activations
    it takes (``nets``) and ``tail(h_1, ..., h_k, m) -> y`` (SI), an SX function.

    Identity matters: the calls of one ModelSpec object share their derivative functions."""

    name: str
    nets: Tuple[str, ...]
    tail: ca.Function


@dataclass(frozen=True)
class ScenarioTree:
    """The branch models of the first step(s) and the models of the later steps, per branch."""

    first: Tuple[ModelSpec, ...]
    later: Tuple[ModelSpec, ...]
    lifts: Dict[str, Lift]
    robust_horizon: int

    @property
    def n_branches(self) -> int:
        return len(self.first)

    def spec(self, b: int, j: int) -> ModelSpec:
        """The model predicting y_{b,j+1} from the regressor of step j of branch b."""
        return (self.first if j < max(self.robust_horizon, 1) else self.later)[b]


def uncertainty_mask(cfg: MpcConfig) -> ca.DM:
    """1 for the outputs that carry the branch uncertainty, else 0 (OUTPUT_NAMES order)."""
    if cfg.uncertain_outputs == "all":
        return ca.DM.ones(N_Y)
    return ca.DM([1.0 if n in cfg.uncertain_outputs else 0.0 for n in OUTPUT_NAMES])


def scenario_tree(art, cfg: MpcConfig) -> ScenarioTree:
    """The lifted models of every branch from a SurrogateArtifact and the MPC configuration."""
    kind = art.kind
    if kind not in KINDS:
        raise ValueError(f"MultiStageMpc: unknown model kind {kind!r} ({', '.join(KINDS)})")
    lifts = {name: Lift(*lifted_first_layer(art, name)) for name in art.nets}
    m = ca.SX.sym("m")
    hs = {n: ca.SX.sym("h_" + n, lifts[n].size) for n in lifts}
    out = heads(art, hs)
    mask = uncertainty_mask(cfg)

    def spec(name, nets, expr):
        return ModelSpec(name, tuple(nets), ca.Function(name, [hs[n] for n in nets] + [m], [expr]))

    mean_net = {"nn": "mean", "cqr": "median", "bll": "features"}[kind]
    nominal = spec("nominal", (mean_net,), out["mean"])
    mean = out["mean"]
    if kind == "nn" or cfg.robust_horizon == 0:
        first = [nominal]
    elif kind == "cqr" and cfg.uncertain_outputs == "all":
        first = [spec("b_up", ("upper",), out["upper"]), nominal, spec("b_lo", ("lower",), out["lower"])]
    elif kind == "cqr":
        first = [spec("b_up", ("median", "upper"), mean + mask * (out["upper"] - mean)), nominal,
                 spec("b_lo", ("median", "lower"), mean + mask * (out["lower"] - mean))]
    else:
        sd = out["std"]
        first = [spec("b_up", ("features",), mean + mask * m * sd), nominal,
                 spec("b_lo", ("features",), mean - mask * m * sd)]
    later = [nominal] * len(first) if cfg.branch_continuation == "nominal" else first
    return ScenarioTree(tuple(first), tuple(later), lifts, cfg.robust_horizon)
