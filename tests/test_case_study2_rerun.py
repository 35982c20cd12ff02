"""A rerun of `sfc sweep --case-study 2` from nothing gives the same results bit for bit: one tiny
size, NN, CQR and BLL, two fresh output directories (each its own store, LocalCluster and worker
processes, so other hash seeds, worker order and pids). Compared byte for byte: every array of the
dataset, every number of the artifacts (weights, scalers, calibration, metrics, training log),
every array of the closed loop's series and every control KPI. Not compared: what only describes
the run (wall times, solve times, dates, host, worker), which the files record beside the results."""
from __future__ import annotations

import json

import numpy as np
import pytest
from support.sweep import rows_of, sweep

TINY = ["--sizes", "300", "--datasets", "1", "--models", "nn", "cqr", "bll", "--steps", "8", "--max-epochs", "15",
        "--workers", "2"]
#: keys that describe how a run went (time, place), not what it computed
VOLATILE = {"wall_s", "train_wall_s", "created_utc", "finished_utc", "host", "worker", "solve_time_mean_s",
            "solve_time_max_s", "build_s", "graph_wall_s", "solve_time_s",
            # the sha256 of a file that records its own wall time (and a zip entry date, in an .npz)
            "dataset_sha256"}
#: results.csv columns of the same kind (timings, where a task ran)
VOLATILE_COLUMNS = {"solve_time_mean_s", "solve_time_max_s", "generate_wall_s", "train_wall_s", "run_wall_s",
                    "generate_worker", "train_worker", "run_worker",
                    # a model's key holds its dataset file's sha256, a run's its model file's: files that
                    # record their wall times, so the names differ while the contents compared below agree
                    "artifact", "run_artifact", "model_key", "run_key"}


def _strip(doc):
    if isinstance(doc, dict):
        return {k: _strip(v) for k, v in doc.items() if k not in VOLATILE}
    if isinstance(doc, list):
        return [_strip(v) for v in doc]
    return doc


def _npz(path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        out = {k: (z[k].dtype.str, z[k].shape, z[k].tobytes()) for k in z.files
               if k != "provenance_json" and k not in VOLATILE}
        if "provenance_json" in z.files:
            out["provenance_json"] = _strip(json.loads(str(z["provenance_json"])))
    return out


def _json(path):
    with open(path, encoding="utf-8") as fh:
        return _strip(json.load(fh))


@pytest.mark.slow
def test_a_rerun_from_nothing_is_bit_identical(tmp_path):
    outs = [tmp_path / "first", tmp_path / "second"]
    for out in outs:
        sweep(out, *TINY, timeout=1800, check=0)
    rows = [sorted(rows_of(out), key=lambda r: r["model"]) for out in outs]
    assert [r["model"] for r in rows[0]] == ["bll", "cqr", "nn"] and all(r["status"] == "ok" for r in rows[0])
    keep = [c for c in rows[0][0] if c not in VOLATILE_COLUMNS]
    assert [[r[c] for c in keep] for r in rows[1]] == [[r[c] for c in keep] for r in rows[0]]
    a, b = outs
    for ra, rb in zip(*rows):
        assert ra["dataset"] == rb["dataset"]                         # the same content key
        assert _npz(a / ra["dataset"]) == _npz(b / rb["dataset"]), ra["dataset"]
        side = ra["dataset"][:-4] + ".json"
        assert _json(a / side) == _json(b / side)
        assert _json(a / ra["artifact"]) == _json(b / rb["artifact"]), ra["model"]
        assert _npz(a / ra["run_artifact"]) == _npz(b / rb["run_artifact"]), ra["model"]
        recs = [out / (r["run_artifact"].rsplit("/", 1)[0] + ".record.json") for out, r in ((a, ra), (b, rb))]
        assert _json(recs[0])["kpis"] == _json(recs[1])["kpis"], ra["model"]
