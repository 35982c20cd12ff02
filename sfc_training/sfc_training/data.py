"""Trajectory datasets (.npz + provenance), validation, NARX regressors and trajectory-wise splits.

Dataset file (written by ``datagen``), one ``.npz`` with

* ``y``  (n_traj, T, 6) float64 -- outputs y_k in SI, order ``Y_NAMES``, sampled every 50 s
* ``u``  (n_traj, T, 4) float64 -- inputs u_k (applied during [t_k, t_{k+1})), order ``U_NAMES``
* ``t_s`` (T,) sample times relative to the first kept sample
* ``traj_seed`` (n_traj,) int64 -- the seed of each trajectory
* ``y_names``, ``u_names`` -- string arrays, checked on load
* ``provenance_json`` -- str, the same JSON as the side-car ``<file>.json``

NARX samples are built per trajectory (no regressor straddles two trajectories) and the splits
train / val / cal / test are made of whole trajectories.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from typing import Dict, Sequence, Tuple

import numpy as np

from sfc_contract.narx import INPUT_NAMES as U_NAMES
from sfc_contract.narx import LAG, N_U, N_Y, build_narx
from sfc_contract.narx import OUTPUT_NAMES as Y_NAMES
from sfc_contract.outputs import atomic_file

SPLITS = ("train", "val", "cal", "test")
DEFAULT_FRACTIONS = (0.7, 0.1, 0.1, 0.1)
# column of w_cryst[k] in the regressor
W_COL = LAG * N_Y + 3


@dataclass
class TrajectoryDataset:
    y: np.ndarray                       # (n_traj, T, 6)
    u: np.ndarray                       # (n_traj, T, 4)
    t_s: np.ndarray                     # (T,)
    traj_seed: np.ndarray               # (n_traj,)
    provenance: Dict = field(default_factory=dict)
    source: str = "<memory>"

    def __post_init__(self):
        validate_dataset(self)

    @property
    def n_traj(self) -> int:
        return self.y.shape[0]

    @property
    def n_samples(self) -> int:
        """Number of NARX samples (regressor/target pairs) this dataset gives."""
        return self.n_traj * (self.y.shape[1] - LAG)


def validate_dataset(ds: TrajectoryDataset) -> None:
    src = ds.source

    def fail(msg):
        raise ValueError(f"dataset {src}: {msg}")

    y = np.asarray(ds.y)
    u = np.asarray(ds.u)
    if y.ndim != 3 or y.shape[2] != N_Y:
        fail(f"'y' must have shape (n_traj, T, {N_Y}) ({', '.join(Y_NAMES)}), got {y.shape}")
    if u.ndim != 3 or u.shape[2] != N_U:
        fail(f"'u' must have shape (n_traj, T, {N_U}) ({', '.join(U_NAMES)}), got {u.shape}")
    if u.shape[:2] != y.shape[:2]:
        fail(f"'y' {y.shape} and 'u' {u.shape} disagree in (n_traj, T)")
    if y.shape[1] < LAG + 2:
        fail(f"trajectories need at least {LAG + 2} samples, got T={y.shape[1]}")
    if y.shape[0] < 1:
        fail("no trajectories")
    for name, a in (("y", y), ("u", u)):
        if not np.issubdtype(a.dtype, np.floating):
            fail(f"'{name}' must be floating point, got {a.dtype}")
        bad = ~np.isfinite(a)
        if bad.any():
            i, k, j = np.argwhere(bad)[0]
            names = Y_NAMES if name == "y" else U_NAMES
            fail(f"'{name}' has {int(bad.sum())} non-finite values (first: trajectory {i}, "
                 f"sample {k}, {names[j]})")
    t = np.asarray(ds.t_s, dtype=float)
    if t.shape != (y.shape[1],):
        fail(f"'t_s' must have shape ({y.shape[1]},), got {t.shape}")
    seeds = np.asarray(ds.traj_seed)
    if seeds.shape != (y.shape[0],):
        fail(f"'traj_seed' must have shape ({y.shape[0]},), got {seeds.shape}")
    ds.y = y.astype(np.float64)
    ds.u = u.astype(np.float64)
    ds.t_s = t
    ds.traj_seed = seeds.astype(np.int64)


def save_dataset(ds: TrajectoryDataset, path: str) -> Tuple[str, str]:
    """Write ``path`` (.npz) and the provenance side-car ``path`` with .json suffix."""
    path = os.fspath(path)
    if not path.endswith(".npz"):
        path += ".npz"
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    prov = dict(ds.provenance)
    prov.setdefault("n_traj", ds.n_traj)
    prov.setdefault("samples_per_traj", int(ds.y.shape[1]))
    prov.setdefault("n_narx_samples", ds.n_samples)
    text = json.dumps(prov, indent=1, sort_keys=True, default=_json_default)
    # each file under a temporary name, renamed at the end (a failure leaves no partial file)
    with atomic_file(path, force=True, suffix=".npz") as tmp:
        np.savez_compressed(tmp, y=ds.y, u=ds.u, t_s=ds.t_s, traj_seed=ds.traj_seed,
                            y_names=np.array(Y_NAMES), u_names=np.array(U_NAMES),
                            provenance_json=np.array(text))
    side = path[:-4] + ".json"
    with atomic_file(side, force=True) as tmp:
        tmp.write_text(text + "\n", encoding="utf-8")
    ds.source = path
    ds.provenance = prov
    return path, side


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def load_dataset(path: str) -> TrajectoryDataset:
    """Load and validate a dataset .npz; ValueError naming the file on any problem."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ValueError(f"dataset {path}: file not found")
    try:
        z = np.load(path, allow_pickle=False)
    except Exception as e:  # zip/format errors
        raise ValueError(f"dataset {path}: cannot read as .npz ({e})") from None
    with z:
        missing = [k for k in ("y", "u") if k not in z.files]
        if missing:
            raise ValueError(f"dataset {path}: missing arrays {missing} (has {z.files})")
        y, u = z["y"], z["u"]
        if "y_names" in z.files and tuple(str(s) for s in z["y_names"]) != Y_NAMES:
            raise ValueError(f"dataset {path}: y_names {list(z['y_names'])} != {list(Y_NAMES)}")
        if "u_names" in z.files and tuple(str(s) for s in z["u_names"]) != U_NAMES:
            raise ValueError(f"dataset {path}: u_names {list(z['u_names'])} != {list(U_NAMES)}")
        T = y.shape[1] if y.ndim == 3 else 0
        t_s = z["t_s"] if "t_s" in z.files else 50.0 * np.arange(T)
        seeds = z["traj_seed"] if "traj_seed" in z.files else np.arange(y.shape[0] if y.ndim else 0)
        prov = json.loads(str(z["provenance_json"])) if "provenance_json" in z.files else {}
    return TrajectoryDataset(y=y, u=u, t_s=t_s, traj_seed=seeds, provenance=prov, source=path)


def file_sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@dataclass
class Split:
    X: np.ndarray          # (N, 40) SI regressors
    Y: np.ndarray          # (N, 6) SI targets
    traj: np.ndarray       # (N,) trajectory index in the dataset
    trajectories: np.ndarray   # the dataset trajectory indices in this split

    @property
    def w(self) -> np.ndarray:
        """w_cryst[k] of each sample."""
        return self.X[:, W_COL]

    def __len__(self):
        return self.X.shape[0]


def split_trajectories(n_traj: int, fractions: Sequence[float] = DEFAULT_FRACTIONS,
                       seed: int = 0) -> Dict[str, np.ndarray]:
    """Assign whole trajectories to train/val/cal/test (each split gets at least one)."""
    if n_traj < len(SPLITS):
        raise ValueError(f"need at least {len(SPLITS)} trajectories for the "
                         f"{'/'.join(SPLITS)} split, got {n_traj}")
    f = np.asarray(fractions, dtype=float)
    if f.shape != (4,) or np.any(f <= 0):
        raise ValueError(f"split fractions must be 4 positive numbers, got {fractions}")
    f = f / f.sum()
    counts = np.maximum(1, np.floor(f * n_traj).astype(int))
    counts[0] = n_traj - counts[1:].sum()
    if counts[0] < 1:
        raise ValueError(f"too few trajectories ({n_traj}) for fractions {fractions}")
    perm = np.random.default_rng(seed).permutation(n_traj)
    out, start = {}, 0
    for name, c in zip(SPLITS, counts):
        out[name] = np.sort(perm[start:start + c])
        start += c
    return out


def make_splits(ds: TrajectoryDataset, fractions: Sequence[float] = DEFAULT_FRACTIONS,
                seed: int = 0) -> Dict[str, Split]:
    """NARX samples per trajectory, grouped by a trajectory-wise split."""
    assign = split_trajectories(ds.n_traj, fractions, seed)
    out = {}
    for name, idx in assign.items():
        Xs, Ys, Ts = [], [], []
        for i in idx:
            X, Y = build_narx(ds.y[i], ds.u[i])
            Xs.append(X)
            Ys.append(Y)
            Ts.append(np.full(X.shape[0], i))
        out[name] = Split(np.vstack(Xs), np.vstack(Ys), np.concatenate(Ts), idx)
    return out


@dataclass
class Scaler:
    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, A: np.ndarray) -> "Scaler":
        mean = A.mean(axis=0)
        std = A.std(axis=0)
        # a constant column (e.g. a dataset with one fixed input) gets std 1: it then carries no
        # information but stays finite
        std = np.where(std > 1e-12 * np.maximum(1.0, np.abs(mean)), std, 1.0)
        return cls(mean, std)

    def transform(self, A):
        return (A - self.mean) / self.std
