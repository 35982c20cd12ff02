"""Torch training of the three NARX surrogates (NN, CQR, BLL) and export to torch-free artifacts.

* NN : 40 -> 30 GELU -> 6, MSE.
* CQR: median net 40 -> 30 GELU -> 6 with MAE; lower / upper nets 40 -> 10 GELU -> 6 with the
  pinball loss at alpha/2 and 1 - alpha/2; conformalised per output on the calibration split with
  the (1 - alpha)(1 + 1/n) empirical quantile ("higher") of E = max(lo - y, y - hi).
* BLL: 40 -> 30 GELU features phi, bias column appended; per output j a Gaussian last layer with
  noise std sigma_e_j and prior std sigma_w_j.  Training loss = negative log marginal likelihood per
  sample (Fiedler et al. 2023) with the last-layer weights as free variables, trained jointly with
  the hidden weights and log sigma_e, log sigma_w (mini-batches, data terms scaled by N/B).  After
  training the closed-form posterior (Lambda = Phi^T Phi / sigma_e^2 + I / sigma_w^2,
  w = Lambda^-1 Phi^T Y / sigma_e^2) is computed in float64 on the whole training split.

Everything is float64, inputs/outputs standardised with the training split's mean/std, Adam with
mini-batches, plateau learning-rate decay and early stopping on the validation loss (best weights
restored), torch.manual_seed(seed) recorded in the artifact.
"""
from __future__ import annotations

import copy
import math
import platform
import time
from dataclasses import asdict, dataclass, replace
from typing import Callable, Dict, Optional

import numpy as np

from sfc_mpc_node.surrogate.artifact import MLP, N_X, N_Y, Dense, SurrogateArtifact

from .data import Scaler, Split

ALPHA = 0.05
BLL_M = 2.0


def _torch():
    import torch
    return torch


@dataclass
class TrainConfig:
    hidden: int = 30
    quantile_hidden: int = 10
    batch_size: int = 256
    lr: float = 3e-3
    max_epochs: int = 400
    patience: int = 40            # epochs without validation improvement before stopping
    lr_patience: int = 12         # epochs without improvement before lr *= lr_decay
    lr_decay: float = 0.4
    min_lr: float = 2e-5
    weight_decay: float = 0.0
    time_budget_s: float = 270.0  # per model (CQR splits it 2:1:1 over its nets); hard stop
    # 1 intra-op thread: these nets are tiny, and with 2 threads on a loaded 2-core machine torch's
    # thread pool spins (measured 15 ms vs 0.9 ms per Adam step).  Never more than 2.
    threads: int = 1
    bll_batch_size: int = 1024
    bll_lr: float = 3e-3
    verbose: bool = False


def _net(torch, n_in, hidden, n_out, seed):
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(n_in, hidden), torch.nn.GELU(),
                               torch.nn.Linear(hidden, n_out)).double()


def _mlp_from_torch(seq) -> MLP:
    lin1, lin2 = seq[0], seq[2]
    return MLP((Dense(lin1.weight.detach().numpy().astype(float).copy(),
                      lin1.bias.detach().numpy().astype(float).copy(), "gelu"),
                Dense(lin2.weight.detach().numpy().astype(float).copy(),
                      lin2.bias.detach().numpy().astype(float).copy(), "linear")))


def pinball(torch, pred, y, tau):
    d = y - pred
    return torch.maximum(tau * d, (tau - 1.0) * d).mean()


def _fit(torch, params, batch_loss: Callable, val_loss: Callable, n_train: int, cfg: TrainConfig,
         seed: int, batch_size: int, lr: float, tag: str, state_of: Callable, load_state: Callable):
    """Adam + mini-batches + plateau lr decay (torch's ReduceLROnPlateau) + early stopping; returns
    a training log dict.

    The plateau rule: an epoch improves when its validation loss is below best * (1 - 1e-9); after
    ``lr_patience`` epochs in a row without improvement the learning rate is multiplied by
    ``lr_decay`` and the count starts again. ``patience=lr_patience - 1`` because the scheduler
    decays once the count *exceeds* its patience; ``eps=0`` so that no decay is skipped for being
    small; ``min_lr`` is not the scheduler's floor but the stop rule below. Early stopping counts
    the same improvements (the scheduler's ``best`` changes exactly when an epoch improves)."""
    opt = torch.optim.Adam(params, lr=lr, weight_decay=cfg.weight_decay)
    plateau = torch.optim.lr_scheduler.ReduceLROnPlateau(
        opt, mode="min", factor=cfg.lr_decay, patience=cfg.lr_patience - 1, threshold=1e-9,
        threshold_mode="rel", cooldown=0, min_lr=0.0, eps=0.0)
    gen = torch.Generator().manual_seed(seed)
    best_state, best_epoch = state_of(), -1
    since_best = 0
    t0 = time.perf_counter()
    epoch = 0
    stop_reason = "max_epochs"
    for epoch in range(cfg.max_epochs):
        perm = torch.randperm(n_train, generator=gen)
        for s in range(0, n_train, batch_size):
            idx = perm[s:s + batch_size]
            if idx.numel() < max(2, batch_size // 8) and s > 0:
                continue   # skip a tiny trailing batch
            opt.zero_grad(set_to_none=True)
            loss = batch_loss(idx)
            loss.backward()
            opt.step()
        with torch.no_grad():
            v = float(val_loss())
        if not math.isfinite(v):
            stop_reason = "non-finite validation loss"
            break
        before = plateau.best
        plateau.step(v)
        best = plateau.best
        if best != before:
            best_state, best_epoch = state_of(), epoch
            since_best = 0
        else:
            since_best += 1
        cur_lr = opt.param_groups[0]["lr"]
        if cfg.verbose and epoch % 20 == 0:
            print(f"  [{tag}] epoch {epoch:4d} val {v:.6g} best {best:.6g} lr {cur_lr:.2e}",
                  flush=True)
        if since_best >= cfg.patience:
            stop_reason = "early stopping (patience)"
            break
        if cur_lr < cfg.min_lr:
            stop_reason = "early stopping (lr below min_lr)"
            break
        if time.perf_counter() - t0 > cfg.time_budget_s:
            stop_reason = "time budget"
            break
    load_state(best_state)
    return {"epochs": epoch + 1, "best_epoch": best_epoch, "best_val_loss": plateau.best,
            "stop_reason": stop_reason, "wall_s": time.perf_counter() - t0}


def _prepare(splits: Dict[str, Split]):
    xs = Scaler.fit(splits["train"].X)
    ys = Scaler.fit(splits["train"].Y)
    return xs, ys


def _train_regressor(torch, Xtr, Ytr, Xv, Yv, hidden, loss_kind, tau, cfg, seed, tag):
    net = _net(torch, N_X, hidden, N_Y, seed)

    def loss_fn(pred, y):
        if loss_kind == "mse":
            return ((pred - y) ** 2).mean()
        if loss_kind == "mae":
            return (pred - y).abs().mean()
        return pinball(torch, pred, y, tau)

    log = _fit(torch, list(net.parameters()),
               batch_loss=lambda idx: loss_fn(net(Xtr[idx]), Ytr[idx]),
               val_loss=lambda: loss_fn(net(Xv), Yv), n_train=Xtr.shape[0], cfg=cfg, seed=seed,
               batch_size=cfg.batch_size, lr=cfg.lr, tag=tag,
               state_of=lambda: copy.deepcopy(net.state_dict()),
               load_state=lambda s: net.load_state_dict(s))
    log["loss"] = loss_kind if loss_kind != "pinball" else f"pinball(tau={tau})"
    return net, log


def _base_training_info(kind, seed, cfg, t_start):
    torch = _torch()
    from .datagen import git_info
    return {**git_info(), "kind": kind, "seed": int(seed), "config": asdict(cfg),
            "optimizer": "Adam",
            "dtype": "float64", "torch_version": torch.__version__,
            "python": platform.python_version(), "threads": torch.get_num_threads(),
            "wall_s": time.perf_counter() - t_start}


def _start(splits, cfg, names=("train", "val")):
    """What every training starts from: torch with ``cfg.threads`` intra-op threads (the default
    configuration if None), the start time, the scalers of the training split and the splits
    ``names`` as scaled tensors."""
    torch = _torch()
    cfg = cfg or TrainConfig()
    torch.set_num_threads(cfg.threads)
    t0 = time.perf_counter()
    xs, ys = _prepare(splits)
    return torch, cfg, t0, xs, ys, _tensors(torch, splits, xs, ys, names)


def _tensors(torch, splits, xs, ys, names=("train", "val")):
    out = {}
    for n in names:
        out[n] = (torch.from_numpy(xs.transform(splits[n].X)).double(),
                  torch.from_numpy(ys.transform(splits[n].Y)).double())
    return out


def train_nn(splits: Dict[str, Split], seed: int = 0, cfg: Optional[TrainConfig] = None,
             modules_out: Optional[dict] = None) -> SurrogateArtifact:
    """NN (MSE).  ``modules_out`` (a dict) receives the trained torch modules (parity tests)."""
    torch, cfg, t0, xs, ys, T = _start(splits, cfg)
    net, log = _train_regressor(torch, *T["train"], *T["val"], cfg.hidden, "mse", None, cfg,
                                seed, "nn")
    if modules_out is not None:
        modules_out["mean"] = net
    info = _base_training_info("nn", seed, cfg, t0)
    info["networks"] = {"mean": log}
    return SurrogateArtifact(kind="nn", nets={"mean": _mlp_from_torch(net)}, x_mean=xs.mean,
                             x_std=xs.std, y_mean=ys.mean, y_std=ys.std, training=info)


def conformal_offset(lo_s: np.ndarray, hi_s: np.ndarray, y_s: np.ndarray, alpha: float
                     ) -> np.ndarray:
    """Per-output CQR offset Q: the ceil((1-alpha)(n+1))-th smallest conformity score
    E = max(lo - y, y - hi) on the n calibration samples, i.e. the (1-alpha)(1+1/n) empirical
    quantile (Romano et al. 2019).  If that rank exceeds n (tiny n) the largest score is used."""
    E = np.maximum(lo_s - y_s, y_s - hi_s)
    n = E.shape[0]
    if n < 1:
        raise ValueError("conformal_offset: empty calibration set")
    k = min(n, int(math.ceil((1.0 - alpha) * (n + 1))))
    return np.sort(E, axis=0)[k - 1]


def train_cqr(splits: Dict[str, Split], seed: int = 0, cfg: Optional[TrainConfig] = None,
              alpha: float = ALPHA, modules_out: Optional[dict] = None) -> SurrogateArtifact:
    torch, cfg, t0, xs, ys, T = _start(splits, cfg, ("train", "val", "cal"))
    logs = {}
    c_med = replace(cfg, time_budget_s=cfg.time_budget_s * 0.5)
    c_q = replace(cfg, time_budget_s=cfg.time_budget_s * 0.25)
    med, logs["median"] = _train_regressor(torch, *T["train"], *T["val"], cfg.hidden, "mae",
                                           None, c_med, seed, "cqr-median")
    lo, logs["lower"] = _train_regressor(torch, *T["train"], *T["val"], cfg.quantile_hidden,
                                         "pinball", alpha / 2, c_q, seed + 1, "cqr-lower")
    hi, logs["upper"] = _train_regressor(torch, *T["train"], *T["val"], cfg.quantile_hidden,
                                         "pinball", 1 - alpha / 2, c_q, seed + 2, "cqr-upper")
    Xc, Yc = T["cal"]
    with torch.no_grad():
        q = conformal_offset(lo(Xc).numpy(), hi(Xc).numpy(), Yc.numpy(), alpha)
    if modules_out is not None:
        modules_out.update(median=med, lower=lo, upper=hi)
    info = _base_training_info("cqr", seed, cfg, t0)
    info["networks"] = logs
    info["calibration_samples"] = int(Xc.shape[0])
    return SurrogateArtifact(kind="cqr", nets={"median": _mlp_from_torch(med),
                                               "lower": _mlp_from_torch(lo),
                                               "upper": _mlp_from_torch(hi)},
                             x_mean=xs.mean, x_std=xs.std, y_mean=ys.mean, y_std=ys.std,
                             alpha=alpha, conformal_offset_scaled=q, training=info)


class BLLModule:
    """Hidden layer + free last-layer weights + per-output log sigma_e, log sigma_w (torch)."""

    def __init__(self, torch, hidden, seed):
        torch.manual_seed(seed)
        self.torch = torch
        self.hidden = torch.nn.Sequential(torch.nn.Linear(N_X, hidden), torch.nn.GELU()).double()
        k = hidden + 1
        self.k = k
        self.W = torch.nn.Parameter(torch.randn(k, N_Y, dtype=torch.float64) / math.sqrt(k))
        self.log_se = torch.nn.Parameter(torch.full((N_Y,), math.log(0.3), dtype=torch.float64))
        self.log_sw = torch.nn.Parameter(torch.zeros(N_Y, dtype=torch.float64))

    def parameters(self):
        return list(self.hidden.parameters()) + [self.W, self.log_se, self.log_sw]

    def phi(self, X):
        h = self.hidden(X)
        return self.torch.cat([h, self.torch.ones(h.shape[0], 1, dtype=h.dtype)], dim=1)

    def neg_log_evidence(self, X, Y, n_total=None):
        """-log p(Y) / N summed over outputs, with the free weights W (data terms scaled N/B)."""
        torch = self.torch
        P = self.phi(X)
        B = X.shape[0]
        N = float(n_total or B)
        s = N / B
        se2 = torch.exp(2 * self.log_se)
        sw2 = torch.exp(2 * self.log_sw)
        G = s * (P.T @ P)
        eye = torch.eye(self.k, dtype=P.dtype)
        Lam = G[None] / se2[:, None, None] + eye[None] / sw2[:, None, None]
        L = torch.linalg.cholesky(Lam)
        logdet = 2.0 * torch.log(torch.diagonal(L, dim1=1, dim2=2)).sum(dim=1)
        R = Y - P @ self.W
        rss = s * (R ** 2).sum(dim=0)
        wn = (self.W ** 2).sum(dim=0)
        nll = 0.5 * (rss / se2 + wn / sw2 + logdet + N * torch.log(se2) + self.k * torch.log(sw2)
                     + N * math.log(2 * math.pi))
        return nll.sum() / N

    def posterior(self, X, Y):
        """Closed-form posterior per output (float64 numpy): mean weights (k,6), cov (6,k,k)."""
        with self.torch.no_grad():
            P = self.phi(X).numpy()
            se2 = np.exp(2 * self.log_se.numpy())
            sw2 = np.exp(2 * self.log_sw.numpy())
        Y = np.asarray(Y)
        G = P.T @ P
        PY = P.T @ Y
        Wm = np.empty((self.k, N_Y))
        C = np.empty((N_Y, self.k, self.k))
        for j in range(N_Y):
            Lam = G / se2[j] + np.eye(self.k) / sw2[j]
            cf = np.linalg.cholesky(Lam)
            Linv = np.linalg.solve(cf, np.eye(self.k))
            Cj = Linv.T @ Linv
            C[j] = 0.5 * (Cj + Cj.T)
            Wm[:, j] = C[j] @ PY[:, j] / se2[j]
        return Wm, C, np.sqrt(se2), np.sqrt(sw2)

    def predictive(self, X, Wm, C):
        """Torch predictive mean and std (scaled) for given posterior (used for validation)."""
        torch = self.torch
        P = self.phi(X)
        Wt = torch.from_numpy(Wm)
        Ct = torch.from_numpy(C)
        mu = P @ Wt
        quad = torch.einsum("ni,jik,nk->nj", P, Ct, P)
        var = torch.exp(2 * self.log_se)[None, :] + quad
        return mu, torch.sqrt(var)


def train_bll(splits: Dict[str, Split], seed: int = 0, cfg: Optional[TrainConfig] = None,
              m: float = BLL_M, modules_out: Optional[dict] = None) -> SurrogateArtifact:
    torch, cfg, t0, xs, ys, T = _start(splits, cfg)
    Xtr, Ytr = T["train"]
    Xv, Yv = T["val"]
    mod = BLLModule(torch, cfg.hidden, seed)
    n = Xtr.shape[0]
    bs = min(cfg.bll_batch_size, n)

    def val_loss():
        # validation negative log predictive density with the closed-form posterior of train
        Wm, C, _, _ = mod.posterior(Xtr, Ytr.numpy())
        mu, sd = mod.predictive(Xv, Wm, C)
        nlpd = 0.5 * (((Yv - mu) / sd) ** 2) + torch.log(sd) + 0.5 * math.log(2 * math.pi)
        return nlpd.mean(dim=0).sum()

    def state_of():
        return ({k: v.clone() for k, v in mod.hidden.state_dict().items()},
                mod.W.detach().clone(), mod.log_se.detach().clone(), mod.log_sw.detach().clone())

    def load_state(s):
        mod.hidden.load_state_dict(s[0])
        with torch.no_grad():
            mod.W.copy_(s[1])
            mod.log_se.copy_(s[2])
            mod.log_sw.copy_(s[3])

    log = _fit(torch, mod.parameters(),
               batch_loss=lambda idx: mod.neg_log_evidence(Xtr[idx], Ytr[idx], n_total=n),
               val_loss=val_loss, n_train=n, cfg=cfg, seed=seed, batch_size=bs, lr=cfg.bll_lr,
               tag="bll", state_of=state_of, load_state=load_state)
    log["loss"] = "negative log marginal likelihood per sample (free last-layer weights)"
    with torch.no_grad():
        log["train_neg_log_evidence_per_sample"] = float(mod.neg_log_evidence(Xtr, Ytr))
    Wm, C, se, sw = mod.posterior(Xtr, Ytr.numpy())
    if modules_out is not None:
        modules_out.update(module=mod, posterior=(Wm, C))
    info = _base_training_info("bll", seed, cfg, t0)
    info["networks"] = {"features+last_layer": log}
    lin = mod.hidden[0]
    feats = MLP((Dense(lin.weight.detach().numpy().copy(), lin.bias.detach().numpy().copy(),
                       "gelu"),))
    return SurrogateArtifact(kind="bll", nets={"features": feats}, x_mean=xs.mean, x_std=xs.std,
                             y_mean=ys.mean, y_std=ys.std, m=m, bll_weights=Wm, bll_sigma_e=se,
                             bll_sigma_w=sw, bll_cov=C, training=info)


TRAINERS = {"nn": train_nn, "cqr": train_cqr, "bll": train_bll}


def train(kind: str, splits: Dict[str, Split], seed: int = 0,
          cfg: Optional[TrainConfig] = None, modules_out: Optional[dict] = None
          ) -> SurrogateArtifact:
    if kind not in TRAINERS:
        raise ValueError(f"unknown model kind {kind!r}; choose one of {sorted(TRAINERS)}")
    for name in ("train", "val", "cal", "test"):
        if name not in splits or len(splits[name]) == 0:
            raise ValueError(f"train({kind}): split {name!r} is missing or empty")
    return TRAINERS[kind](splits, seed=seed, cfg=cfg, modules_out=modules_out)


def torch_predict(art: SurrogateArtifact, X: np.ndarray) -> Dict[str, np.ndarray]:
    """Independent torch (float64) forward pass of an artifact, for parity tests."""
    torch = _torch()
    Xt = torch.from_numpy((np.asarray(X, float) - art.x_mean) / art.x_std)

    def run(net: MLP, a):
        for layer in net.layers:
            lin = torch.nn.Linear(layer.W.shape[1], layer.W.shape[0]).double()
            with torch.no_grad():
                lin.weight.copy_(torch.from_numpy(layer.W))
                lin.bias.copy_(torch.from_numpy(layer.b))
                a = lin(a)
                if layer.activation == "gelu":
                    a = torch.nn.functional.gelu(a)
        return a

    ysd, ym = art.y_std, art.y_mean
    out = {}
    with torch.no_grad():
        if art.kind == "nn":
            out["mean"] = run(art.nets["mean"], Xt).numpy() * ysd + ym
        elif art.kind == "cqr":
            q = art.conformal_offset_scaled
            out["mean"] = run(art.nets["median"], Xt).numpy() * ysd + ym
            out["lower"] = (run(art.nets["lower"], Xt).numpy() - q) * ysd + ym
            out["upper"] = (run(art.nets["upper"], Xt).numpy() + q) * ysd + ym
        else:
            h = run(art.nets["features"], Xt)
            P = torch.cat([h, torch.ones(h.shape[0], 1, dtype=h.dtype)], dim=1)
            mu = P @ torch.from_numpy(art.bll_weights)
            quad = torch.einsum("ni,jik,nk->nj", P, torch.from_numpy(art.bll_cov), P)
            sd = torch.sqrt(torch.from_numpy(art.bll_sigma_e ** 2)[None] + quad)
            out["mean"] = mu.numpy() * ysd + ym
            out["std"] = sd.numpy() * ysd
            out["lower"] = out["mean"] - art.m * out["std"]
            out["upper"] = out["mean"] + art.m * out["std"]
    return out
