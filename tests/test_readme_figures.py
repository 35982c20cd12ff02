"""README's tables of figures are rendered from the committed results file docs/bench_results.csv
(scripts/render_readme.py), which ``sfc bench`` writes and merges (sfc_bench.runner): README and the
file agree, a disagreement fails, and a run of some benchmarks updates only their figures."""
from __future__ import annotations

import csv
import importlib.util
import re
import sys
import types
from pathlib import Path

import pytest
from conftest import ROOT

from sfc_bench import runner as bench

README = Path(ROOT) / "README.md"
RESULTS = Path(ROOT) / "docs" / "bench_results.csv"


def _render_module():
    spec = importlib.util.spec_from_file_location("render_readme", Path(ROOT) / "scripts" / "render_readme.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


render = _render_module()


def test_readme_tables_are_the_results_file_rendered():
    """Every generated block of README is what the results file renders (run
    ``python scripts/render_readme.py`` after a ``make bench``), and every table is in README."""
    text = README.read_text(encoding="utf-8")
    assert sorted(render.blocks(text)) == sorted([*render.TABLES, *render.GRIDS])
    assert render.update(text, render.read_results(RESULTS)) == text
    assert render.main(["--check"]) == 0


def test_a_figure_that_differs_from_readme_fails_the_check(tmp_path, capsys):
    rows = list(csv.DictReader(RESULTS.open(newline="", encoding="utf-8")))
    row = next(r for r in rows if r["figure"] == "plant_hour_s")
    row["value"] = "9.99"
    changed = tmp_path / "results.csv"
    bench.write_results(changed, rows)
    assert render.main(["--check", "--results", str(changed)]) == 1
    assert "9.99 s" in capsys.readouterr().out
    readme = tmp_path / "README.md"
    readme.write_text(README.read_text(encoding="utf-8"), encoding="utf-8")
    assert render.main(["--readme", str(readme), "--results", str(changed)]) == 0      # rewrites it
    assert "| 9.99 s |" in readme.read_text(encoding="utf-8")
    assert render.main(["--check", "--readme", str(readme), "--results", str(changed)]) == 0


def test_a_figure_missing_from_the_results_file_is_an_error(tmp_path):
    rows = [r for r in csv.DictReader(RESULTS.open(newline="", encoding="utf-8")) if r["figure"] != "train_cqr_s"]
    short = tmp_path / "results.csv"
    bench.write_results(short, rows)
    with pytest.raises(KeyError, match="train_cqr_s"):
        render.main(["--check", "--results", str(short)])
    rows = [r for r in csv.DictReader(RESULTS.open(newline="", encoding="utf-8")) if r["figure"] != "demo_s"]
    bench.write_results(short, rows)
    with pytest.raises(KeyError, match="demo_s"):
        render.render("install", render.read_results(short))
    text = "x\n<!-- figures:begin nosuch -->\n<!-- figures:end -->\n"
    with pytest.raises(ValueError, match="nosuch"):
        render.update(text, render.read_results(RESULTS))


def test_results_file_rows_say_where_each_figure_comes_from():
    """One row per figure with the columns sfc bench writes; each value a number, a commit, a UTC
    date, and its source: a seeded row names the record it was carried over from."""
    assert render.COLUMNS == bench.COLUMNS
    rows = bench.read_results(RESULTS)
    assert rows and [r["figure"] for r in rows] == list(render.read_results(RESULTS))
    for r in rows:
        float(r["value"])
        assert re.fullmatch(r"[0-9a-f]{7,40}(\+dirty)?", r["commit"]), r
        assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", r["date"]), r
        assert r["unit"] and r["source"], r
        if r["source"].startswith("seeded"):
            assert re.search(r"(README\.md|docs/[a-z_0-9]+\.md) at [0-9a-f]{7}", r["source"]), r
        elif r["source"].startswith(".ci/run"):      # the suite's own figures: what pytest printed
            assert r["figure"].startswith("make_test_") and "pytest's last line: " in r["source"], r
        else:
            # sfc bench, or one benchmark module run directly (python -m <module> ...)
            assert (r["source"].startswith("sfc bench") or r["source"].startswith(f"python -m {r['module']}")) \
                and r["module"] and float(r["load_avg"]) >= 0, r
    shown = {f for rows_ in render.TABLES.values() for _, figures, _ in rows_ for f in figures}
    shown |= {f for _, cells in render.GRIDS.values() for row in cells for c in row for f in render.FIGURE.findall(c)}
    assert shown <= {r["figure"] for r in rows}


def _fake_benchmarks(monkeypatch, figures):
    """Two benchmark modules in place of sfc bench's: ``fake_a`` prints ``figures``, ``fake_b``
    fails."""
    a = types.ModuleType("fake_a")
    a.run = lambda quick: list(figures)
    b = types.ModuleType("fake_b")

    def broken(quick):
        raise RuntimeError("broken benchmark")

    b.run = broken
    monkeypatch.setitem(sys.modules, "fake_a", a)
    monkeypatch.setitem(sys.modules, "fake_b", b)
    monkeypatch.setattr(bench, "MODULES", ("fake_a", "fake_b"))


def _old_rows():
    return [{"figure": "kept_s", "value": "1.5", "unit": "s", "module": "fake_b", "commit": "abcdef0",
             "date": "2026-12-01T00:00:00Z", "load_avg": "", "source": "seeded: README.md at abcdef0"},
            {"figure": "plant_x_ms", "value": "3", "unit": "ms", "module": "fake_a", "commit": "abcdef0",
             "date": "2026-12-01T00:00:00Z", "load_avg": "", "source": "seeded: README.md at abcdef0"}]


def test_bench_merges_only_the_figures_it_printed(tmp_path, monkeypatch, capsys):
    """A run replaces the rows of the figures it printed (commit, date, load and command of this
    run), appends new figures and keeps every other row; a failing module changes nothing."""
    _fake_benchmarks(monkeypatch, [("plant_x_ms", 0.25, "ms"), ("new_steps", 1523.0, "steps")])
    path = tmp_path / "results.csv"
    bench.write_results(path, _old_rows())
    assert bench.main(["--results", str(path), "--only", "fake_*"]) == 1      # fake_b failed
    assert "plant_x_ms: 0.25 ms" in capsys.readouterr().out
    rows = bench.read_results(path)
    assert [r["figure"] for r in rows] == ["kept_s", "plant_x_ms", "new_steps"]
    assert rows[0] == _old_rows()[0]
    for r, value in zip(rows[1:], ("0.25", "1523")):
        assert r["value"] == value and r["module"] == "fake_a" and r["source"] == "sfc bench --only fake_*"
        assert re.fullmatch(r"[0-9a-f]{7,40}(\+dirty)?", r["commit"]), r            # this checkout's HEAD
        assert r["date"].endswith("Z") and float(r["load_avg"]) >= 0, r

    _fake_benchmarks(monkeypatch, [("plant_x_ms", 0.5, "ms")])
    assert bench.main(["--results", str(path), "--only", "fake_a"]) == 0
    again = bench.read_results(path)
    assert [r["value"] for r in again] == ["1.5", "0.5", "1523"]


def test_quick_runs_and_no_results_write_nothing(tmp_path, monkeypatch):
    _fake_benchmarks(monkeypatch, [("plant_x_ms", 0.25, "ms")])
    path = tmp_path / "results.csv"
    bench.write_results(path, _old_rows())
    before = path.read_text()
    monkeypatch.setattr(bench, "default_results_path", lambda: path)
    assert bench.main(["--quick", "--only", "fake_a"]) == 0
    assert bench.main(["--no-results", "--only", "fake_a"]) == 0
    assert path.read_text() == before
    assert bench.main(["--only", "fake_a"]) == 0               # a full run: the default file
    assert bench.read_results(path)[1]["value"] == "0.25"


def test_a_broken_results_file_stops_before_any_benchmark(tmp_path, monkeypatch):
    ran = []
    _fake_benchmarks(monkeypatch, [])
    sys.modules["fake_a"].run = lambda quick: ran.append(1) or []
    path = tmp_path / "results.csv"
    path.write_text("figure,value\nx,1\n")
    with pytest.raises(ValueError, match="header"):
        bench.main(["--results", str(path), "--only", "fake_a"])
    assert not ran
