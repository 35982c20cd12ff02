"""The scenario tree's models as plain arrays, for the condensed SQP (:mod:`.sqp`).

Every model the tree uses at a (branch, step) -- the nominal model, the CQR / BLL branch models --
is one hidden layer on the unscaled SI regressor x (40,), written in one form::

    h = A x + c                                   (nh,)   the stacked first layers of its nets
    y = W_out s(h) + b_out + sum_k e_{o_k} kappa_k sqrt(e2_k + phi' C_k phi),   phi = [s(h); 1]

with s the per-unit activation (GELU or identity).  The NN mean and the CQR median are the linear
part alone; a CQR branch stacks the median and the upper (lower) net with the output mask folded
into W_out (y = (1 - mask) mean + mask quantile); a BLL branch is its mean (linear in the features)
plus kappa = +-m * y_std on every uncertain output, with the posterior covariance C and the noise
variance e2 of that output.  Units the spec does not use are zero rows (h = 0, s(0) = 0, W_out 0),
so that every spec has the same width ``nh`` and the kernels need no branching.

The same tree as :func:`.scenarios.scenario_tree` (CasADi) builds: robust horizon 0 or 1,
``branch_continuation``, ``uncertain_outputs``, ``m_bll``.  A net with another structure than one
hidden layer + a linear output layer (the BLL feature net: one hidden layer) raises
:class:`Unsupported`; the controller then solves with Ipopt.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Tuple

import numpy as np

from sfc_contract.narx import N_X, N_Y, OUTPUT_NAMES

from .config import MpcConfig

ACT_LINEAR, ACT_GELU = 0, 1


class Unsupported(ValueError):
    """The artifact has a structure the condensed SQP does not cover."""


@dataclass
class TreeArrays:
    """Every spec of the tree as padded arrays, and which spec predicts each (branch, step)."""

    A: np.ndarray           # (ns, nh, 40)
    c: np.ndarray           # (ns, nh)
    act: np.ndarray         # (ns, nh) int: ACT_LINEAR / ACT_GELU
    W: np.ndarray           # (ns, 6, nh)
    bo: np.ndarray          # (ns, 6)
    sq_n: np.ndarray        # (ns,) int: number of square-root terms
    sq_out: np.ndarray      # (ns, 6) int: their output rows
    sq_kappa: np.ndarray    # (ns, 6)
    sq_e2: np.ndarray       # (ns, 6)
    sq_C: np.ndarray        # (ns, 6, nh + 1, nh + 1): phi = [s(h) (nh); 1]
    width: np.ndarray       # (ns,) int: the units each spec uses (the rest are the zero padding)
    spec_of: np.ndarray     # (nb, N) int
    names: Tuple[str, ...]  # spec names (nominal, b_up, b_lo)

    @property
    def nh(self) -> int:
        return self.A.shape[1]

    @property
    def n_branches(self) -> int:
        return self.spec_of.shape[0]


def _mask(cfg: MpcConfig) -> np.ndarray:
    if cfg.uncertain_outputs == "all":
        return np.ones(N_Y)
    return np.array([1.0 if n in cfg.uncertain_outputs else 0.0 for n in OUTPUT_NAMES])


def _first_layer(art, name: str):
    net = art.nets[name]
    first = net.layers[0]
    W1, b1 = np.asarray(first.W, float), np.asarray(first.b, float)
    if first.activation not in ("gelu", "linear"):
        raise Unsupported(f"condensed SQP: net {name!r} has activation {first.activation!r}")
    A = W1 / art.x_std[None, :]
    c = b1 - W1 @ (art.x_mean / art.x_std)
    act = np.full(W1.shape[0], ACT_GELU if first.activation == "gelu" else ACT_LINEAR)
    return A, c, act


def _head(art, name: str):
    """(W2, b2) of a two-layer net whose output layer is linear."""
    net = art.nets[name]
    if len(net.layers) != 2 or net.layers[1].activation != "linear":
        raise Unsupported(f"condensed SQP: net {name!r} is not one hidden layer + a linear output layer "
                          f"({len(net.layers)} layers)")
    return np.asarray(net.layers[1].W, float), np.asarray(net.layers[1].b, float)


class _Spec:
    def __init__(self, name: str):
        self.name = name
        self.A: List[np.ndarray] = []
        self.c: List[np.ndarray] = []
        self.act: List[np.ndarray] = []
        self.W: List[np.ndarray] = []
        self.bo = np.zeros(N_Y)
        self.sq: List[Tuple[int, float, float, np.ndarray]] = []

    def add_net(self, A, c, act, W):
        self.A.append(A)
        self.c.append(c)
        self.act.append(act)
        self.W.append(W)

    @property
    def width(self) -> int:
        return sum(a.shape[0] for a in self.A)


def tree_arrays(art, cfg: MpcConfig, m_value: float) -> TreeArrays:
    """The tree of ``cfg`` on artifact ``art`` (kind nn / cqr / bll) as :class:`TreeArrays`."""
    kind = art.kind
    ystd, ymean = np.asarray(art.y_std, float), np.asarray(art.y_mean, float)
    mask = _mask(cfg)
    specs: List[_Spec] = []

    def mlp_part(spec: _Spec, net: str, coef: np.ndarray, offset: np.ndarray):
        """Adds coef * (ystd * (W2 s(h_net) + b2 + offset) + ymean) to the spec's output."""
        A, c, act = _first_layer(art, net)
        W2, b2 = _head(art, net)
        spec.add_net(A, c, act, (coef * ystd)[:, None] * W2)
        spec.bo = spec.bo + coef * (ystd * (b2 + offset) + ymean)

    zero = np.zeros(N_Y)
    one = np.ones(N_Y)
    if kind in ("nn", "cqr"):
        mean_net = "mean" if kind == "nn" else "median"
        nominal = _Spec("nominal")
        mlp_part(nominal, mean_net, one, zero)
        if kind == "nn" or cfg.robust_horizon == 0:
            first = [nominal]
        else:
            q = np.asarray(art.conformal_offset_scaled, float)
            up, lo = _Spec("b_up"), _Spec("b_lo")
            if cfg.uncertain_outputs == "all":
                mlp_part(up, "upper", one, q)
                mlp_part(lo, "lower", one, -q)
            else:
                mlp_part(up, "median", 1.0 - mask, zero)
                mlp_part(up, "upper", mask, q)
                mlp_part(lo, "median", 1.0 - mask, zero)
                mlp_part(lo, "lower", mask, -q)
            first = [up, nominal, lo]
    elif kind == "bll":
        net = art.nets["features"]
        if len(net.layers) != 1:
            raise Unsupported(f"condensed SQP: the BLL feature net has {len(net.layers)} layers (1 supported)")
        A, c, act = _first_layer(art, "features")
        k = A.shape[0]
        Wb = np.asarray(art.bll_weights, float)           # (k + 1, 6)
        cov = np.asarray(art.bll_cov, float)              # (6, k + 1, k + 1)
        e2 = np.asarray(art.bll_sigma_e, float) ** 2

        def bll_spec(name: str, sign: float) -> _Spec:
            s = _Spec(name)
            s.add_net(A, c, act, ystd[:, None] * Wb[:k].T)
            s.bo = ystd * Wb[k] + ymean
            if sign:
                for o in np.flatnonzero(mask):
                    s.sq.append((int(o), sign * m_value * ystd[o], float(e2[o]), cov[o]))
            return s

        nominal = bll_spec("nominal", 0.0)
        first = [nominal] if cfg.robust_horizon == 0 else [bll_spec("b_up", 1.0), nominal, bll_spec("b_lo", -1.0)]
    else:
        raise Unsupported(f"condensed SQP: unknown model kind {kind!r}")
    later = [nominal] * len(first) if cfg.branch_continuation == "nominal" else first
    for s in first + later:
        if s not in specs:
            specs.append(s)
    nb, N = len(first), cfg.horizon
    spec_of = np.zeros((nb, N), dtype=np.int64)
    for b in range(nb):
        for j in range(N):
            s = first[b] if j < max(cfg.robust_horizon, 1) else later[b]
            spec_of[b, j] = specs.index(s)
    ns, nh = len(specs), max(s.width for s in specs)
    out = TreeArrays(A=np.zeros((ns, nh, N_X)), c=np.zeros((ns, nh)), act=np.zeros((ns, nh), dtype=np.int64),
                     W=np.zeros((ns, N_Y, nh)), bo=np.zeros((ns, N_Y)), sq_n=np.zeros(ns, dtype=np.int64),
                     sq_out=np.zeros((ns, N_Y), dtype=np.int64), sq_kappa=np.zeros((ns, N_Y)),
                     sq_e2=np.ones((ns, N_Y)), sq_C=np.zeros((ns, N_Y, nh + 1, nh + 1)),
                     width=np.array([s.width for s in specs], dtype=np.int64), spec_of=spec_of,
                     names=tuple(s.name for s in specs))
    for i, s in enumerate(specs):
        w = s.width
        out.A[i, :w] = np.vstack(s.A)
        out.c[i, :w] = np.concatenate(s.c)
        out.act[i, :w] = np.concatenate(s.act)
        out.W[i, :, :w] = np.hstack(s.W)
        out.bo[i] = s.bo
        out.sq_n[i] = len(s.sq)
        for t, (o, kap, e2o, C) in enumerate(s.sq):
            kk = C.shape[0] - 1                       # features; the bias is the last row / column
            out.sq_out[i, t], out.sq_kappa[i, t], out.sq_e2[i, t] = o, kap, e2o
            out.sq_C[i, t, :kk, :kk] = C[:kk, :kk]
            out.sq_C[i, t, :kk, nh] = C[:kk, kk]
            out.sq_C[i, t, nh, :kk] = C[kk, :kk]
            out.sq_C[i, t, nh, nh] = C[kk, kk]
    return out
