"""sfc generate / train / evaluate entry points, end to end on a tiny simulated dataset."""
import json
import os

import numpy as np
import pytest

from sfc_mpc_node.surrogate import load_artifact
from sfc_training.cli import DEFAULT_MODELS_DIR, evaluate_main, generate_main, train_main
from sfc_training.data import load_dataset


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    path = str(d / "tiny.npz")
    rc = generate_main(["--out", path, "--samples", "400", "--samples-per-traj", "60",
                        "--seed", "5", "--workers", "2", "--no-progress"])
    assert rc == 0
    return d, path


def test_generate_writes_dataset_and_provenance(tiny):
    d, path = tiny
    ds = load_dataset(path)
    assert ds.n_samples >= 400 and ds.n_traj >= 8
    prov = json.loads((d / "tiny.json").read_text())
    assert prov["seed"] == 5 and len(prov["traj_seeds"]) == ds.n_traj
    assert prov["plant_params"] and prov["samples_per_traj"] == ds.y.shape[1]
    assert "git_commit" in prov and prov["n_invalid_held"] >= 0
    # physically sensible outputs, inputs inside the window
    assert np.all((ds.y[..., 0] > 280) & (ds.y[..., 0] < 340))
    assert np.all((ds.y[..., 5] > 1e-5) & (ds.y[..., 5] < 2e-3))
    assert np.all(ds.u[..., 3] >= 0.001) and np.all(ds.u[..., 3] <= 0.01)
    # same seed -> same data (seeded per trajectory, independent of worker scheduling)
    again = str(d / "again.npz")
    assert generate_main(["--out", again, "--samples", "400", "--samples-per-traj", "60",
                          "--seed", "5", "--workers", "1", "--no-progress"]) == 0
    np.testing.assert_array_equal(load_dataset(again).y, ds.y)


def test_train_and_evaluate(tiny, capsys):
    d, path = tiny
    out = {}
    for kind in ("nn", "cqr", "bll"):
        out[kind] = str(d / f"{kind}.json")
        assert train_main([kind, "--data", path, "--out", out[kind], "--seed", "3",
                           "--max-epochs", "3", "--no-steady-state"]) == 0
        art = load_artifact(out[kind])
        assert art.training["seed"] == 3 and art.provenance["dataset_file"] == "tiny.npz"
        assert "mse_scaled_mean" in art.metrics["test"]
    capsys.readouterr()
    png = str(d / "fig6.png")
    assert evaluate_main(["--data", path, "--models", *out.values(), "--plot", png,
                          "--no-steady-state"]) == 0
    text = capsys.readouterr().out
    assert "Table 1" in text and "1.69e-3" not in text and "0.00169" in text
    assert "Coverage [%] (ours)" in text and "test split of the training dataset" in text
    with open(png, "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"


def test_cli_refuses_bad_input(tiny, tmp_path, capsys):
    _, path = tiny
    z = dict(np.load(path))
    z["y"][1, 3, 2] = np.nan
    bad = str(tmp_path / "nan.npz")
    np.savez(bad, **z)
    assert train_main(["nn", "--data", bad, "--out", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert "non-finite" in err and "nan.npz" in err and "c_pm_kgkg" in err
    z = dict(np.load(path))
    z["y"] = z["y"][..., :5]
    bad2 = str(tmp_path / "shape.npz")
    np.savez(bad2, **z)
    assert evaluate_main(["--data", bad2]) == 2
    assert "shape" in capsys.readouterr().err
    art = json.loads(open(os.path.join(DEFAULT_MODELS_DIR, "nn.json")).read())
    art["version"] = 99
    p = tmp_path / "v99.json"
    p.write_text(json.dumps(art))
    assert evaluate_main(["--data", path, "--models", str(p)]) == 2
    assert "version 99" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:             # refused while parsing (sfc_contract.argtypes)
        generate_main(["--out", str(tmp_path / "g.npz"), "--samples", "0"])
    assert stop.value.code == 2 and "--samples" in capsys.readouterr().err
    assert not (tmp_path / "g.npz").exists()
