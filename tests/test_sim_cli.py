"""`sfc simulate` (sfc_plant.sim.cli:main): schedule in, outlet trajectory out, clear errors."""
import csv

import pytest

from sfc_plant.sim.cli import INPUT_COLUMNS, OUTPUT_COLUMNS, main

HEADER = ",".join(INPUT_COLUMNS)


def _write(tmp_path, rows, header=HEADER, name="in.csv"):
    f = tmp_path / name
    f.write_text(header + "\n" + "\n".join(rows) + "\n")
    return f


def _read(f):
    with open(f, newline="") as fh:
        r = list(csv.DictReader(fh))
    return r


ROW0 = "0,3.3333e-7,3.3333e-7,1e-5,0.01,0.19,323.15,323.15"
ROW1 = "300,6.6667e-7,3.3333e-7,1e-5,0.005,0.19,323.15,323.15"


def test_simulate_schedule(tmp_path):
    f = _write(tmp_path, [ROW0, ROW1])
    out = tmp_path / "out.csv"
    assert main(["--inputs", str(f), "--output", str(out), "--duration", "600", "--seed", "3",
                 "--no-progress"]) == 0
    rows = _read(out)
    assert list(rows[0].keys()) == OUTPUT_COLUMNS
    assert len(rows) == 13 and float(rows[-1]["time_s"]) == 600.0
    assert float(rows[5]["q_pm_m3s"]) == pytest.approx(3.3333e-7)    # u_k applied during [t_k, t_k+1)
    assert float(rows[6]["q_pm_m3s"]) == pytest.approx(6.6667e-7)
    assert float(rows[6]["w_cryst"]) == 0.005
    last = rows[-1]
    assert 300 < float(last["t_pm_k"]) < 330 and int(last["particle_count"]) > 0
    # same seed -> same file; the default duration is the last time + one sample
    out2 = tmp_path / "out2.csv"
    assert main(["--inputs", str(f), "--output", str(out2), "--duration", "600", "--seed", "3",
                 "--no-progress"]) == 0
    assert out.read_text() == out2.read_text()
    out3 = tmp_path / "out3.csv"
    assert main(["--inputs", str(f), "--output", str(out3), "--sample-time", "25", "--no-progress"]) == 0
    assert float(_read(out3)[-1]["time_s"]) == 325.0


def test_simulate_from_steady_state_and_saved_state(tmp_path):
    f = _write(tmp_path, [ROW0])
    out = tmp_path / "o.csv"
    st = tmp_path / "s.npz"
    assert main(["--inputs", str(f), "--output", str(out), "--duration", "100", "--steady-state",
                 "--save-state", str(st), "--no-progress"]) == 0
    r = _read(out)
    assert int(r[0]["particle_count"]) > 0 and abs(float(r[0]["t_pm_k"]) - float(r[-1]["t_pm_k"])) < 0.05
    out2 = tmp_path / "o2.csv"
    assert main(["--inputs", str(f), "--output", str(out2), "--duration", "100", "--state", str(st),
                 "--no-progress"]) == 0
    assert float(_read(out2)[0]["t_pm_k"]) == float(r[-1]["t_pm_k"])


def test_old_pickle_state_is_one_line_and_exit_2(tmp_path, capsys):
    import pickle

    f = _write(tmp_path, [ROW0])
    old = tmp_path / "old.pkl"
    old.write_bytes(pickle.dumps({"format": "sfc-sim-state", "version": 1}))
    assert main(["--inputs", str(f), "--output", str(tmp_path / "o.csv"), "--state", str(old),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"sfc simulate: error: {old}: a pickle simulator state")


@pytest.mark.parametrize("rows, header, word", [
    ([ROW0], "time_s,q_pm_m3s,q_air_m3s", "missing columns"),
    ([ROW0, "100,abc,3e-7,1e-5,0.01,0.19,323.15,323.15"], HEADER, ":3: column q_pm_m3s"),
    ([ROW0, "100,-3e-7,3e-7,1e-5,0.01,0.19,323.15,323.15"], HEADER, ":3: PlantInputs.q_pm_m3s"),
    ([ROW0, "0,3e-7,3e-7,1e-5,0.01,0.19,323.15,323.15"], HEADER, "does not increase"),
    (["10,3e-7,3e-7,1e-5,0.01,0.19,323.15,323.15"], HEADER, "time_s = 0"),
    ([ROW0, "100,nan,3e-7,1e-5,0.01,0.19,323.15,323.15"], HEADER, "not finite"),
    ([ROW0, "100,3e-7,3e-7"], HEADER, "fields"),
    ([], HEADER, "no data rows"),
])
def test_bad_csv_is_refused_clearly(tmp_path, capsys, rows, header, word):
    f = _write(tmp_path, rows, header=header)
    assert main(["--inputs", str(f), "--output", str(tmp_path / "o.csv"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert word in err and str(f) in err, err


def test_bad_options(tmp_path, capsys):
    f = _write(tmp_path, [ROW0])
    assert main(["--inputs", str(f), "--output", str(tmp_path / "o.csv"), "--sample-time", "7"]) == 2
    assert "multiple" in capsys.readouterr().err
    assert main(["--inputs", str(tmp_path / "missing.csv"), "--output", str(tmp_path / "o.csv")]) == 2
    assert "cannot open" in capsys.readouterr().err
    bad = tmp_path / "p.yaml"
    bad.write_text("length_m: -3\n")
    assert main(["--inputs", str(f), "--output", str(tmp_path / "o.csv"), "--params", str(bad)]) == 2
    assert "length_m" in capsys.readouterr().err
