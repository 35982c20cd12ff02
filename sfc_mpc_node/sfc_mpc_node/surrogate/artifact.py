"""Surrogate artifact: dataclasses, JSON (de)serialisation, validation, numpy forward pass.

See the package docstring (``sfc_mpc_node.surrogate``) for the JSON schema.  Everything here is
numpy only (plus scipy's ``erf`` when available); torch is never imported.  The NARX names, lag and
sample time are the contract's (:mod:`sfc_contract.narx`).
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Any, Dict, Optional, Tuple

import numpy as np

from sfc_contract.narx import INPUT_NAMES, LAG, N_U, N_X, N_Y, OUTPUT_NAMES, SAMPLE_TIME_S, x_names
from sfc_contract.outputs import atomic_file

try:  # exact erf, vectorised
    from scipy.special import erf as _erf
except Exception:  # pragma: no cover - scipy is in the venv; keep a numpy-only fallback
    _erf = np.vectorize(math.erf, otypes=[float])

FORMAT = "sfc-narx-surrogate"
VERSION = 1
KINDS = ("nn", "cqr", "bll")
ACTIVATIONS = ("gelu", "linear")
# the contract's NARX names, re-exported for the surrogate's users
__all__ = ["FORMAT", "VERSION", "KINDS", "ACTIVATIONS", "LAG", "SAMPLE_TIME_S", "N_U", "N_X", "N_Y",
           "OUTPUT_NAMES", "INPUT_NAMES", "x_names", "Dense", "MLP", "SurrogateArtifact", "gelu_np",
           "validate", "artifact_from_dict", "load_artifact", "save_artifact"]

# which networks each kind carries (name -> required output width; None = any hidden width)
_NETS = {
    "nn": {"mean": N_Y},
    "cqr": {"median": N_Y, "lower": N_Y, "upper": N_Y},
    "bll": {"features": None},
}


def gelu_np(z: np.ndarray) -> np.ndarray:
    """Exact GELU 0.5 z (1 + erf(z / sqrt 2)) (torch's default, approximate='none')."""
    return 0.5 * z * (1.0 + _erf(z / math.sqrt(2.0)))


# --------------------------------------------------------------------------------------------
# dataclasses
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Dense:
    """One affine layer z = W a + b followed by ``activation``; W has shape (out, in)."""
    W: np.ndarray
    b: np.ndarray
    activation: str

    def forward(self, a: np.ndarray) -> np.ndarray:
        z = a @ self.W.T + self.b
        return gelu_np(z) if self.activation == "gelu" else z


@dataclass(frozen=True)
class MLP:
    """A chain of Dense layers acting on scaled inputs (rows are samples)."""
    layers: Tuple[Dense, ...]

    @property
    def n_in(self) -> int:
        return self.layers[0].W.shape[1]

    @property
    def n_out(self) -> int:
        return self.layers[-1].W.shape[0]

    def forward(self, a: np.ndarray) -> np.ndarray:
        for layer in self.layers:
            a = layer.forward(a)
        return a

    def to_json(self) -> dict:
        return {"layers": [{"W": layer.W.tolist(), "b": layer.b.tolist(), "activation": layer.activation}
                           for layer in self.layers]}


@dataclass
class SurrogateArtifact:
    """A validated, torch-free NARX surrogate (see package docstring for the JSON schema).

    All networks act on *scaled* quantities: xs = (x - x_mean) / x_std, y = ys * y_std + y_mean.
    ``predict_numpy`` and ``build_casadi`` take the unscaled SI regressor and return SI outputs.
    """
    kind: str
    nets: Dict[str, MLP]
    x_mean: np.ndarray
    x_std: np.ndarray
    y_mean: np.ndarray
    y_std: np.ndarray
    lag: int = LAG
    sample_time_s: float = SAMPLE_TIME_S
    y_names: Tuple[str, ...] = OUTPUT_NAMES
    u_names: Tuple[str, ...] = INPUT_NAMES
    # cqr
    alpha: Optional[float] = None
    conformal_offset_scaled: Optional[np.ndarray] = None   # (6,) Q_{1-alpha} per output, scaled
    # bll
    m: Optional[float] = None
    bll_weights: Optional[np.ndarray] = None      # (k+1, 6) posterior mean, bias row last
    bll_sigma_e: Optional[np.ndarray] = None      # (6,) noise std (scaled units)
    bll_sigma_w: Optional[np.ndarray] = None      # (6,) prior weight std (scaled units)
    bll_cov: Optional[np.ndarray] = None          # (6, k+1, k+1) posterior covariance Lambda^-1
    metrics: Dict[str, Any] = field(default_factory=dict)
    provenance: Dict[str, Any] = field(default_factory=dict)
    training: Dict[str, Any] = field(default_factory=dict)
    source: str = "<memory>"

    def __post_init__(self):
        validate(self)

    # ---- numpy reference implementation ---------------------------------------------------
    def _check_x(self, X) -> Tuple[np.ndarray, bool]:
        X = np.asarray(X, dtype=float)
        single = X.ndim == 1
        if single:
            X = X[None, :]
        if X.ndim != 2 or X.shape[1] != N_X:
            raise ValueError(f"{self.source}: regressor must have shape (N, {N_X}) or ({N_X},), "
                             f"got {np.shape(X)}")
        if not np.all(np.isfinite(X)):
            bad = np.argwhere(~np.isfinite(X))[0]
            raise ValueError(f"{self.source}: non-finite regressor value at row {bad[0]}, "
                             f"column {bad[1]} ({x_names(self.lag)[bad[1]]})")
        return X, single

    def features(self, X) -> np.ndarray:
        """BLL only: last-layer features [phi(xs), 1] of shape (N, k+1)."""
        if self.kind != "bll":
            raise ValueError(f"{self.source}: features() exists only for kind 'bll'")
        X, _ = self._check_x(X)
        h = self.nets["features"].forward((X - self.x_mean) / self.x_std)
        return np.hstack([h, np.ones((h.shape[0], 1))])

    def predict_numpy(self, X) -> Dict[str, np.ndarray]:
        """(N, 40) unscaled SI regressor -> dict of (N, 6) SI arrays.

        nn: {'mean'}; cqr: {'mean' (median net), 'lower', 'upper'};
        bll: {'mean', 'std', 'lower', 'upper'} with lower/upper = mean -/+ m * std.
        A 1-D input of length 40 gives 1-D outputs.
        """
        X, single = self._check_x(X)
        xs = (X - self.x_mean) / self.x_std
        ys, ss = self.y_std, self.y_mean
        out: Dict[str, np.ndarray] = {}
        if self.kind == "nn":
            out["mean"] = self.nets["mean"].forward(xs) * ys + ss
        elif self.kind == "cqr":
            q = self.conformal_offset_scaled
            out["mean"] = self.nets["median"].forward(xs) * ys + ss
            out["lower"] = (self.nets["lower"].forward(xs) - q) * ys + ss
            out["upper"] = (self.nets["upper"].forward(xs) + q) * ys + ss
        else:
            h = self.nets["features"].forward(xs)
            phi = np.hstack([h, np.ones((h.shape[0], 1))])
            mu_s = phi @ self.bll_weights
            quad = np.einsum("ni,jik,nk->nj", phi, self.bll_cov, phi)
            std_s = np.sqrt(self.bll_sigma_e ** 2 + quad)
            out["mean"] = mu_s * ys + ss
            out["std"] = std_s * ys
            out["lower"] = out["mean"] - self.m * out["std"]
            out["upper"] = out["mean"] + self.m * out["std"]
        if single:
            out = {k: v[0] for k, v in out.items()}
        return out

    # ---- serialisation ---------------------------------------------------------------------
    def to_json(self) -> dict:
        d: Dict[str, Any] = {
            "format": FORMAT,
            "version": VERSION,
            "kind": self.kind,
            "lag": int(self.lag),
            "sample_time_s": float(self.sample_time_s),
            "y_names": list(self.y_names),
            "u_names": list(self.u_names),
            "x_names": x_names(self.lag),
            "x_scaler": {"mean": self.x_mean.tolist(), "std": self.x_std.tolist()},
            "y_scaler": {"mean": self.y_mean.tolist(), "std": self.y_std.tolist()},
            "networks": {k: v.to_json() for k, v in self.nets.items()},
        }
        if self.kind == "cqr":
            d["cqr"] = {"alpha": float(self.alpha),
                        "conformal_offset_scaled": self.conformal_offset_scaled.tolist()}
        if self.kind == "bll":
            d["bll"] = {"m": float(self.m),
                        "mean_weights": self.bll_weights.tolist(),
                        "sigma_e": self.bll_sigma_e.tolist(),
                        "sigma_w": self.bll_sigma_w.tolist(),
                        "posterior_cov": self.bll_cov.tolist()}
        d["metrics"] = _jsonable(self.metrics)
        d["provenance"] = _jsonable(self.provenance)
        d["training"] = _jsonable(self.training)
        return d


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------
def _fail(src: str, msg: str):
    raise ValueError(f"surrogate artifact {src}: {msg}")


def _vec(src, name, a, n=None):
    a = np.asarray(a, dtype=float)
    if a.ndim != 1 or (n is not None and a.shape[0] != n):
        _fail(src, f"{name} must be a vector of length {n}, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        _fail(src, f"{name} contains non-finite values (NaN/inf)")
    return a


def validate(art: SurrogateArtifact) -> None:
    """Check kinds, shapes and finiteness; raise ValueError naming the file and the problem."""
    src = art.source
    if art.kind not in KINDS:
        _fail(src, f"kind must be one of {KINDS}, got {art.kind!r}")
    if int(art.lag) != LAG:
        _fail(src, f"lag must be {LAG} (NARX convention), got {art.lag}")
    st = art.sample_time_s
    if isinstance(st, bool) or not isinstance(st, (int, float)) or not math.isfinite(st) or st <= 0:
        _fail(src, f"sample_time_s must be a positive number of seconds, got {st!r}")
    if tuple(art.y_names) != OUTPUT_NAMES:
        _fail(src, f"y_names must be {list(OUTPUT_NAMES)}, got {list(art.y_names)}")
    if tuple(art.u_names) != INPUT_NAMES:
        _fail(src, f"u_names must be {list(INPUT_NAMES)}, got {list(art.u_names)}")
    art.x_mean = _vec(src, "x_scaler.mean", art.x_mean, N_X)
    art.x_std = _vec(src, "x_scaler.std", art.x_std, N_X)
    art.y_mean = _vec(src, "y_scaler.mean", art.y_mean, N_Y)
    art.y_std = _vec(src, "y_scaler.std", art.y_std, N_Y)
    if np.any(art.x_std <= 0) or np.any(art.y_std <= 0):
        _fail(src, "scaler std entries must be > 0")
    need = _NETS[art.kind]
    if set(art.nets) != set(need):
        _fail(src, f"kind {art.kind!r} needs networks {sorted(need)}, got {sorted(art.nets)}")
    for name, width in need.items():
        net = art.nets[name]
        if not net.layers:
            _fail(src, f"network {name!r} has no layers")
        n_in = N_X
        for i, layer in enumerate(net.layers):
            where = f"network {name!r} layer {i}"
            if layer.activation not in ACTIVATIONS:
                _fail(src, f"{where}: activation must be one of {ACTIVATIONS}, "
                           f"got {layer.activation!r}")
            if layer.W.ndim != 2 or layer.W.shape[1] != n_in:
                _fail(src, f"{where}: W must have shape (out, {n_in}), got {layer.W.shape}")
            if layer.b.shape != (layer.W.shape[0],):
                _fail(src, f"{where}: b must have shape ({layer.W.shape[0]},), got {layer.b.shape}")
            if not (np.all(np.isfinite(layer.W)) and np.all(np.isfinite(layer.b))):
                _fail(src, f"{where}: non-finite weights (NaN/inf)")
            n_in = layer.W.shape[0]
        if width is not None:
            if n_in != width:
                _fail(src, f"network {name!r} must output {width} values, outputs {n_in}")
            if net.layers[-1].activation != "linear":
                _fail(src, f"network {name!r}: the output layer must be linear")
    if art.kind == "cqr":
        if art.alpha is None or not (0.0 < float(art.alpha) < 1.0):
            _fail(src, f"cqr.alpha must be in (0, 1), got {art.alpha}")
        art.conformal_offset_scaled = _vec(src, "cqr.conformal_offset_scaled",
                                           art.conformal_offset_scaled, N_Y)
    if art.kind == "bll":
        k = art.nets["features"].n_out + 1
        if art.m is None or not (float(art.m) > 0.0 and math.isfinite(float(art.m))):
            _fail(src, f"bll.m must be a positive number, got {art.m}")
        w = np.asarray(art.bll_weights, dtype=float)
        if w.shape != (k, N_Y):
            _fail(src, f"bll.mean_weights must have shape ({k}, {N_Y}) (features + bias row), "
                       f"got {w.shape}")
        if not np.all(np.isfinite(w)):
            _fail(src, "bll.mean_weights contains non-finite values (NaN/inf)")
        art.bll_weights = w
        art.bll_sigma_e = _vec(src, "bll.sigma_e", art.bll_sigma_e, N_Y)
        art.bll_sigma_w = _vec(src, "bll.sigma_w", art.bll_sigma_w, N_Y)
        if np.any(art.bll_sigma_e <= 0) or np.any(art.bll_sigma_w <= 0):
            _fail(src, "bll.sigma_e and bll.sigma_w must be > 0")
        c = np.asarray(art.bll_cov, dtype=float)
        if c.shape != (N_Y, k, k):
            _fail(src, f"bll.posterior_cov must have shape ({N_Y}, {k}, {k}), got {c.shape}")
        if not np.all(np.isfinite(c)):
            _fail(src, "bll.posterior_cov contains non-finite values (NaN/inf)")
        scale = max(1e-300, float(np.max(np.abs(c))))
        if np.max(np.abs(c - np.transpose(c, (0, 2, 1)))) > 1e-9 * scale:
            _fail(src, "bll.posterior_cov must be symmetric")
        for j in range(N_Y):
            if np.linalg.eigvalsh(c[j]).min() < -1e-9 * scale:
                _fail(src, f"bll.posterior_cov[{j}] ({OUTPUT_NAMES[j]}) is not positive semidefinite")
        art.bll_cov = c
    for name in ("metrics", "provenance", "training"):
        if not isinstance(getattr(art, name), dict):
            _fail(src, f"{name} must be a JSON object")


# --------------------------------------------------------------------------------------------
# JSON I/O
# --------------------------------------------------------------------------------------------
def _get(d, key, src, where=""):
    if not isinstance(d, dict) or key not in d:
        _fail(src, f"missing key {where + key!r}")
    return d[key]


def _arr(x, src, name):
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        _fail(src, f"{name} is not a (ragged-free) numeric array")
    if a.dtype == object:
        _fail(src, f"{name} is not a (ragged-free) numeric array")
    return a


def _mlp_from_json(d, src, name) -> MLP:
    layers = _get(d, "layers", src, f"networks.{name}.")
    if not isinstance(layers, list) or not layers:
        _fail(src, f"networks.{name}.layers must be a non-empty list")
    out = []
    for i, layer in enumerate(layers):
        p = f"networks.{name}.layers[{i}]."
        out.append(Dense(W=_arr(_get(layer, "W", src, p), src, p + "W"),
                         b=_arr(_get(layer, "b", src, p), src, p + "b"),
                         activation=str(_get(layer, "activation", src, p))))
    return MLP(tuple(out))


def artifact_from_dict(d: dict, source: str = "<dict>") -> SurrogateArtifact:
    """Build and validate an artifact from its parsed JSON dictionary."""
    src = source
    if not isinstance(d, dict):
        _fail(src, "top level must be a JSON object")
    fmt = d.get("format")
    if fmt != FORMAT:
        _fail(src, f"format must be {FORMAT!r}, got {fmt!r}")
    ver = d.get("version")
    if ver != VERSION:
        _fail(src, f"artifact version {ver!r} is not supported by this code (expects version "
                   f"{VERSION}); retrain or convert the model")
    kind = _get(d, "kind", src)
    if kind not in KINDS:
        _fail(src, f"kind must be one of {KINDS}, got {kind!r}")
    xs = _get(d, "x_scaler", src)
    ys = _get(d, "y_scaler", src)
    nets_d = _get(d, "networks", src)
    if not isinstance(nets_d, dict):
        _fail(src, "networks must be a JSON object")
    nets = {k: _mlp_from_json(v, src, k) for k, v in nets_d.items()}
    kw: Dict[str, Any] = {}
    if kind == "cqr":
        c = _get(d, "cqr", src)
        kw["alpha"] = _get(c, "alpha", src, "cqr.")
        kw["conformal_offset_scaled"] = _arr(_get(c, "conformal_offset_scaled", src, "cqr."),
                                             src, "cqr.conformal_offset_scaled")
    if kind == "bll":
        b = _get(d, "bll", src)
        kw["m"] = _get(b, "m", src, "bll.")
        for key, attr in (("mean_weights", "bll_weights"), ("sigma_e", "bll_sigma_e"),
                          ("sigma_w", "bll_sigma_w"), ("posterior_cov", "bll_cov")):
            kw[attr] = _arr(_get(b, key, src, "bll."), src, "bll." + key)
    return SurrogateArtifact(
        kind=kind, nets=nets,
        x_mean=_arr(_get(xs, "mean", src, "x_scaler."), src, "x_scaler.mean"),
        x_std=_arr(_get(xs, "std", src, "x_scaler."), src, "x_scaler.std"),
        y_mean=_arr(_get(ys, "mean", src, "y_scaler."), src, "y_scaler.mean"),
        y_std=_arr(_get(ys, "std", src, "y_scaler."), src, "y_scaler.std"),
        lag=_get(d, "lag", src), sample_time_s=_get(d, "sample_time_s", src),
        y_names=tuple(_get(d, "y_names", src)), u_names=tuple(_get(d, "u_names", src)),
        metrics=d.get("metrics", {}) or {}, provenance=d.get("provenance", {}) or {},
        training=d.get("training", {}) or {}, source=src, **kw)


def load_artifact(path) -> SurrogateArtifact:
    """Read and validate an artifact JSON file; ValueError (naming the file) when it is bad."""
    path = os.fspath(path)
    try:
        with open(path, "r", encoding="utf-8") as fh:
            d = json.load(fh)
    except FileNotFoundError:
        raise ValueError(f"surrogate artifact {path}: file not found") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"surrogate artifact {path}: not valid JSON ({e})") from None
    except UnicodeDecodeError:
        raise ValueError(f"surrogate artifact {path}: not UTF-8 text (not an artifact JSON)") from None
    except IsADirectoryError:
        raise ValueError(f"surrogate artifact {path}: a directory, not an artifact JSON file") from None
    except OSError as e:
        raise ValueError(f"surrogate artifact {path}: cannot read it ({e.strerror or e})") from None
    if not isinstance(d, dict):
        raise ValueError(f"surrogate artifact {path}: not a JSON object")
    return artifact_from_dict(d, source=path)


def save_artifact(art: SurrogateArtifact, path) -> str:
    """Validate and write ``art`` as JSON (exact float round trip). Returns the path."""
    path = os.fspath(path)
    validate(art)
    d = art.to_json()
    text = json.dumps(d, allow_nan=False, separators=(",", ":"))
    # replaces an existing file (the caller decides, e.g. sfc train --force); disk full, Ctrl-C:
    # no partial file left behind
    with atomic_file(path, force=True) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.write("\n")
    art.source = path
    return path

