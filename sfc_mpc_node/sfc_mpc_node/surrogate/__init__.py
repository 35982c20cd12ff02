"""Torch-free NARX surrogate artifacts (numpy + casadi): load, validate, predict, build CasADi.

Usage (docs/architecture.md)::

    from sfc_contract.paths import model_path
    from sfc_mpc_node.surrogate import load_artifact, build_casadi
    art = load_artifact(model_path("cqr"))   # the shipped sfc_mpc_node/models/cqr.json
    fns = build_casadi(art)          # casadi.Function x (40, unscaled SI) -> y (6, SI)
    fns["mean"], fns["lower"], fns["upper"]      # cqr and bll; bll also fns["std"]
    fns["all"]                       # cqr: x -> (mean, lower, upper); bll: (mean, lower, upper, std)
    art.predict_numpy(X)             # (N, 40) -> dict of (N, 6); numpy reference implementation

NARX convention: x_k = [y_k, y_{k-1}, y_{k-2}, y_{k-3}, u_k, u_{k-1}, u_{k-2}, u_{k-3}] with
y = (t_pm_k, t_tm_k, c_pm_kgkg, d10_m, d50_m, d90_m) and u = (q_pm_m3s, q_tm_m3s, q_air_m3s,
w_cryst); the prediction is y_{k+1}.  The names, the lag and the helpers ``regressor``,
``shift_regressor``, ``build_narx`` are the contract's (:mod:`sfc_contract.narx`), re-exported here.

JSON schema (format "sfc-narx-surrogate", version 1)
----------------------------------------------------
::

    {
      "format": "sfc-narx-surrogate",          # required, exact
      "version": 1,                            # required, exact; other versions are refused
      "kind": "nn" | "cqr" | "bll",
      "lag": 4, "sample_time_s": 50.0,
      "y_names": [6 names as above], "u_names": [4 names as above],
      "x_names": [40 names "t_pm_k[k]", ..., "w_cryst[k-3]"],     # informative only
      "x_scaler": {"mean": [40], "std": [40]},  # xs = (x - mean) / std        (std > 0)
      "y_scaler": {"mean": [6],  "std": [6]},   # y  = ys * std + mean
      "networks": {NAME: {"layers": [{"W": [[out x in]], "b": [out],
                                      "activation": "gelu" | "linear"}, ...]}},
          # nn : {"mean"}                      40 -> 30 gelu -> 6 linear
          # cqr: {"median", "lower", "upper"}  40 -> 30 / 10 / 10 gelu -> 6 linear
          # bll: {"features"}                  40 -> 30 gelu (no output layer; see "bll")
          # gelu is the exact 0.5 z (1 + erf(z / sqrt 2)); networks act on scaled values
      "cqr": {"alpha": 0.05,
              "conformal_offset_scaled": [6]},  # Q_{1-alpha} per output in scaled units:
          # lower = (NN_lo(xs) - Q) * y_std + y_mean, upper = (NN_up(xs) + Q) * y_std + y_mean,
          # mean = NN_median(xs) * y_std + y_mean
      "bll": {"m": 2.0,
              "mean_weights": [[k+1 x 6]],      # posterior mean; phi = [features(xs), 1]
              "sigma_e": [6], "sigma_w": [6],   # noise / prior std (scaled units)
              "posterior_cov": [6 x (k+1) x (k+1)]},   # Lambda_j^-1 per output
          # mean_s = phi^T W, var_s_j = sigma_e_j^2 + phi^T C_j phi,
          # mean = mean_s * y_std + y_mean, std = sqrt(var_s) * y_std, interval mean -/+ m std
      "metrics":    {...},   # free-form: test MSE (scaled), coverage, widths, ...
      "provenance": {...},   # dataset file, seed, sizes, simulator params, git commit
      "training":   {...}    # seed, epochs, optimiser, wall time, torch version
    }

Loading validates everything (format, version, kind, names, every shape, finiteness, positive
stds, symmetric PSD covariances) and raises ValueError naming the file and the problem.
"""
from sfc_contract.narx import (
    INPUT_NAMES,
    LAG,
    N_U,
    N_X,
    N_Y,
    OUTPUT_NAMES,
    SAMPLE_TIME_S,
    build_narx,
    regressor,
    shift_regressor,
    x_names,
)

from .artifact import (
    FORMAT,
    KINDS,
    MLP,
    VERSION,
    Dense,
    SurrogateArtifact,
    artifact_from_dict,
    gelu_np,
    load_artifact,
    save_artifact,
    validate,
)
from .casadi_builder import build_casadi, evaluate_casadi, gelu_ca

__all__ = [
    "FORMAT", "VERSION", "KINDS", "LAG", "N_U", "N_X", "N_Y", "SAMPLE_TIME_S", "INPUT_NAMES",
    "OUTPUT_NAMES", "Dense", "MLP", "SurrogateArtifact", "artifact_from_dict", "gelu_np",
    "load_artifact", "save_artifact", "validate", "x_names", "build_casadi", "evaluate_casadi", "gelu_ca",
    "build_narx", "regressor", "shift_regressor",
]
