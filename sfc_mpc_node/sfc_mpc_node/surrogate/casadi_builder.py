"""Turn a SurrogateArtifact into CasADi expressions and functions (SX graphs, exact erf GELU).

Every function of :func:`build_casadi` maps the UNSCALED SI regressor x (40x1) to an UNSCALED SI
output (6x1); scaling is inside the graph.  Input name 'x', output name 'y'.

The pieces are public for the MPC, which lifts the first layer of every net out of the graph
(:func:`lifted_first_layer`) and builds the rest on the pre-activations (:func:`heads`):

    h_net = A x + c                       first affine map of the net, input scaling folded in
    heads(art, {net: h_net}, m)           the model's outputs (SI) from those pre-activations
"""
from __future__ import annotations

import math
from typing import Dict, Mapping, Tuple

import casadi as ca
import numpy as np

from sfc_contract.narx import N_X

from .artifact import MLP, SurrogateArtifact, validate


def gelu_ca(z):
    """Exact GELU for CasADi symbols (matches torch.nn.GELU(approximate='none'))."""
    return 0.5 * z * (1.0 + ca.erf(z / math.sqrt(2.0)))


def mlp_tail(net: MLP, z):
    """The rest of an MLP after its first affine map: the first layer's activation on the
    pre-activation ``z``, then the remaining layers."""
    a = gelu_ca(z) if net.layers[0].activation == "gelu" else z
    for layer in net.layers[1:]:
        a = ca.mtimes(ca.DM(layer.W), a) + ca.DM(layer.b)
        if layer.activation == "gelu":
            a = gelu_ca(a)
    return a


def lifted_first_layer(art: SurrogateArtifact, name: str) -> Tuple[np.ndarray, np.ndarray]:
    """(A, c) with ``A x + c`` = the first affine map of net ``name`` on the UNSCALED regressor x
    (the input scaling xs = (x - mean) / std folded in)."""
    net = art.nets[name]
    W1, b1 = np.asarray(net.layers[0].W), np.asarray(net.layers[0].b)
    return W1 / art.x_std[None, :], b1 - W1 @ (art.x_mean / art.x_std)


def heads(art: SurrogateArtifact, h: Mapping[str, object], m=None) -> Dict[str, object]:
    """The model's SI outputs from the first-layer pre-activations ``h`` (net name -> expression):

    nn : 'mean'
    cqr: 'mean' (median net), 'lower' (lower net - Q), 'upper' (upper net + Q)
    bll: 'mean', 'std' (sqrt(sigma_e^2 + phi^T C phi), SI); with ``m`` (a number or a symbol)
         also 'lower' / 'upper' = mean -/+ m std

    Only the nets named in ``h`` are built (e.g. only 'median' for the CQR mean)."""
    ystd, ymean = ca.DM(art.y_std), ca.DM(art.y_mean)
    out: Dict[str, object] = {}
    if art.kind == "nn":
        out["mean"] = mlp_tail(art.nets["mean"], h["mean"]) * ystd + ymean
    elif art.kind == "cqr":
        q = ca.DM(art.conformal_offset_scaled)
        if "median" in h:
            out["mean"] = mlp_tail(art.nets["median"], h["median"]) * ystd + ymean
        if "lower" in h:
            out["lower"] = (mlp_tail(art.nets["lower"], h["lower"]) - q) * ystd + ymean
        if "upper" in h:
            out["upper"] = (mlp_tail(art.nets["upper"], h["upper"]) + q) * ystd + ymean
    else:
        phi = ca.vertcat(mlp_tail(art.nets["features"], h["features"]), 1.0)
        out["mean"] = ca.mtimes(ca.DM(art.bll_weights.T), phi) * ystd + ymean
        var_s = ca.vertcat(*[ca.mtimes(phi.T, ca.mtimes(ca.DM(art.bll_cov[j]), phi))
                             for j in range(art.bll_cov.shape[0])]) + ca.DM(art.bll_sigma_e ** 2)
        out["std"] = ca.sqrt(var_s) * ystd
        if m is not None:
            out["lower"] = out["mean"] - m * out["std"]
            out["upper"] = out["mean"] + m * out["std"]
    return out


#: the outputs of build_casadi per kind, in the order of its 'all' function
OUTPUTS = {"nn": ("mean",), "cqr": ("mean", "lower", "upper"), "bll": ("mean", "lower", "upper", "std")}


def build_casadi(art: SurrogateArtifact, sym=ca.SX) -> Dict[str, ca.Function]:
    """Dict of casadi.Function x(40, SI) -> y(6, SI).

    nn : 'mean'
    cqr: 'mean' (median net), 'lower' (lower net - Q), 'upper' (upper net + Q),
         'all' (x -> [mean, lower, upper])
    bll: 'mean', 'std', 'lower' (mean - m std), 'upper' (mean + m std),
         'all' (x -> [mean, lower, upper, std])
    ``sym`` may be casadi.SX (default, fastest evaluation) or casadi.MX.
    """
    validate(art)
    x = sym.sym("x", N_X)
    xs = (x - ca.DM(art.x_mean)) / ca.DM(art.x_std)
    h = {}
    for name, net in art.nets.items():
        first = net.layers[0]
        h[name] = ca.mtimes(ca.DM(first.W), xs) + ca.DM(first.b)
    outs = heads(art, h, float(art.m) if art.kind == "bll" else None)
    order = OUTPUTS[art.kind]
    fns = {name: ca.Function(name, [x], [outs[name]], ["x"], ["y"]) for name in order}
    if len(order) > 1:
        fns["all"] = ca.Function("all", [x], [outs[n] for n in order], ["x"], list(order))
    return fns


def evaluate_casadi(fn: ca.Function, X) -> np.ndarray:
    """Evaluate a single-output function on many rows (N,40) -> (N,6) via fn.map."""
    X = np.asarray(X, dtype=float)
    if X.ndim == 1:
        return np.asarray(fn(X)).ravel()
    res = fn.map(X.shape[0])(X.T)
    return np.asarray(res).T
