#!/usr/bin/env python3
"""Render README's tables of figures from the committed results file docs/bench_results.csv.

    python scripts/render_readme.py            # rewrite the generated tables in README.md
    python scripts/render_readme.py --check    # exit 1 with a diff when README and the file disagree

README holds each generated table between ``<!-- figures:begin NAME -->`` and
``<!-- figures:end -->``; NAME is a key of :data:`TABLES` (which figures each row shows, with what
description and target) or of :data:`GRIDS` (tables whose cells name their figures). The values,
units, commits, dates and loads come only from the results file, which ``make bench`` (``sfc
bench``) writes and merges (sfc_bench/sfc_bench/runner.py); a figure a table names that the file lacks is an
error, not an empty cell. tests/test_readme_figures.py runs the check.
"""
from __future__ import annotations

import argparse
import csv
import difflib
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
RESULTS = ROOT / "docs" / "bench_results.csv"
#: the results file's columns (sfc_bench.runner.COLUMNS writes them; the test checks both agree)
COLUMNS = ("figure", "value", "unit", "module", "commit", "date", "load_avg", "source")
BEGIN = re.compile(r"<!-- figures:begin ([a-z0-9_]+) -->")
END = "<!-- figures:end -->"

#: table name -> rows of (description in markdown, the figures it shows, target)
TABLES = {
    "bench": (
        ("`setup_noop_s` (no-op re-run of `make setup`)", ("setup_noop_s",), "seconds"),
        ("`plant_step_ms_nominal` (one 5 s step at 20/20/600 mL/min, w 0.01, agglomeration on)",
         ("plant_step_ms_nominal",), "≤ 1 ms"),
        ("`plant_step_ms_slowest` (the slowest of the benchmark's operating points)",
         ("plant_step_ms_slowest",), "–"),
        ("`plant_hour_s` (3600 s of plant time)", ("plant_hour_s",), "≤ 1 s"),
        ("`plant_rss_growth_mb_24h`", ("plant_rss_growth_mb_24h",), "flat"),
        ("`lockstep_steps_per_10s` (plant + estimator + instant responder, separate processes)",
         ("lockstep_steps_per_10s",), "≥ 200"),
        ("`recorder_msgs_per_s` / `recorder_lost_msgs` (1000 msg/s OutletMeasurement offered for 30 s)",
         ("recorder_msgs_per_s", "recorder_lost_msgs"), "1000, none lost"),
        ("`recorder_capacity_msgs_per_s` (8000 msg/s offered for 5 s: what the recorder kept per second; "
         "8000 means it kept all the load generator offers, the generator's ceiling, a lower bound of the "
         "recorder's capacity)", ("recorder_capacity_msgs_per_s",), "–"),
        ("`recorder_lost_msgs_under_flood` (sfc run's graph, 30 steps, a 5000 msg/s valid setpoint flood from "
         "`rogue_publisher`)", ("recorder_lost_msgs_under_flood",), "0"),
        ("`soak_rss_growth_mb_<node>` (soak_24h, CQR: recorder / estimator / MPC / plant)",
         ("soak_rss_growth_mb_recorder", "soak_rss_growth_mb_estimator", "soak_rss_growth_mb_mpc",
          "soak_rss_growth_mb_plant"), "flat"),
        ("`soak_control_steps` / `soak_wall_s`", ("soak_control_steps", "soak_wall_s"), "no miss, bag complete"),
        ("`lockstep_signed_steps_per_10s` / `flood_lockstep_steps_per_10s` (signed loop without / with a "
         "5000 msg/s rogue setpoint flood)", ("lockstep_signed_steps_per_10s", "flood_lockstep_steps_per_10s"),
         "–"),
        ("`flood_lockstep_ratio` (with / without the setpoint flood, one run)", ("flood_lockstep_ratio",),
         "≥ 0.5"),
        ("`lockstep_signed_all_steps_per_10s` / `loop_auth_sign_us` / `loop_auth_verify_us` (every loop "
         "message signed and verified)",
         ("lockstep_signed_all_steps_per_10s", "loop_auth_sign_us", "loop_auth_verify_us"), "–"),
        ("`flood_inputs_lockstep_ratio` / `flood_misses` (forged outlet + state samples at 5000 msg/s from "
         "another host, emulated: the rogues in their own network namespace and on their own CPU; "
         "docs/authority.md)", ("flood_inputs_lockstep_ratio", "flood_misses"), "ratio ≥ 0.5, 0 misses"),
        ("`flood_inputs_lockstep_ratio_shared_cpus` (the same flood on the loop's own cores: a CPU attack, "
         "docs/authority.md)", ("flood_inputs_lockstep_ratio_shared_cpus",), "–"),
        ("`bridge_msgs_per_s` (4000 msg/s offered to one Foxglove WebSocket client)", ("bridge_msgs_per_s",),
         "–"),
        ("`lockstep_steps_per_10s_bridge_none` / `_bridge_client`",
         ("lockstep_steps_per_10s_bridge_none", "lockstep_steps_per_10s_bridge_client"), "no stall"),
        ("`sweep_closed_loops_per_hour_1w` / `_2w` (6 case-study-1 loops, models cached)",
         ("sweep_closed_loops_per_hour_1w", "sweep_closed_loops_per_hour_2w"), "2 workers ≥ 1.7× one"),
        ("`closed_loop_inprocess_s` / `closed_loop_graph_s` (one 150-step CQR run, set-up included)",
         ("closed_loop_inprocess_s", "closed_loop_graph_s"), "–"),
        ("`sweep_default_grid_s` (case study 2, default grid, 2 workers)", ("sweep_default_grid_s",),
         "≤ 20 min"),
        ("`datagen_50k_s` (50 000 samples, 2 workers)", ("datagen_50k_s",), "≤ 15 min"),
        ("`train_nn_s` / `train_cqr_s` / `train_bll_s`", ("train_nn_s", "train_cqr_s", "train_bll_s"),
         "≤ 5 min each"),
        ("`mpc_solve_ms_median_nn` / `_max_nn` (the condensed SQP, 20 closed-loop states, shipped artifacts)",
         ("mpc_solve_ms_median_nn", "mpc_solve_ms_max_nn"), "median ≤ 4 ms, max ≤ 30 ms"),
        ("`mpc_solve_ms_median_cqr` / `_max_cqr`", ("mpc_solve_ms_median_cqr", "mpc_solve_ms_max_cqr"),
         "median ≤ 10 ms (aim 5), max ≤ 30 ms"),
        ("`mpc_solve_ms_median_bll` / `_max_bll`", ("mpc_solve_ms_median_bll", "mpc_solve_ms_max_bll"),
         "median ≤ 12 ms, max ≤ 30 ms"),
        ("`mpc_speedup_vs_ipopt_cqr` / `mpc_ipopt_solve_ms_median_cqr` (Ipopt on the full NLP, interleaved)",
         ("mpc_speedup_vs_ipopt_cqr", "mpc_ipopt_solve_ms_median_cqr"), "≥ 4×"),
        ("`mpc_same_optimum_share_nn` / `_cqr` / `_bll` (Ipopt's optimum: \\|ΔJ\\|/max(1,\\|J\\|) and "
         "\\|Δu0\\| ≤ 1e-6)", ("mpc_same_optimum_share_nn", "mpc_same_optimum_share_cqr",
                                 "mpc_same_optimum_share_bll"), "1"),
        ("`mpc_speedup_vs_dompc_cqr` / `mpc_dompc_solve_ms_median_cqr` / `mpc_dompc_same_optimum_share_cqr`",
         ("mpc_speedup_vs_dompc_cqr", "mpc_dompc_solve_ms_median_cqr", "mpc_dompc_same_optimum_share_cqr"),
         "≥ 100× (aim 200)"),
        ("`mpc_speedup_vs_dompc_bll` / `mpc_dompc_solve_ms_median_bll` / `mpc_dompc_same_optimum_share_bll`",
         ("mpc_speedup_vs_dompc_bll", "mpc_dompc_solve_ms_median_bll", "mpc_dompc_same_optimum_share_bll"),
         "≥ 100× (aim 300)"),
        *((f"`restart_held_steps_{r}` / `restart_samples_lost_{r}` / `restart_wall_s_{r}` / "
           f"`restart_accepted_{r}` ({r} SIGKILLed at start-up, mid-run, the last steps; 2 seeds; docs/faults.md)",
           (f"restart_held_steps_{r}", f"restart_samples_lost_{r}", f"restart_wall_s_{r}", f"restart_accepted_{r}"),
           "≤ 2 / 0 / – / 1" if r == "mpc" else "0 / 0 / – / 1")
          for r in ("mpc", "estimator", "plant", "recorder", "bridge")),
        ("`restart_outlets_differing_plant` (outlets that differ from the same run uninterrupted)",
         ("restart_outlets_differing_plant",), "0"),
        ("`checkpoint_ms_per_step` / `plant_step_ms` / `checkpoint_share_of_step` (the plant's checkpoint)",
         ("checkpoint_ms_per_step", "plant_step_ms", "checkpoint_share_of_step"), "share ≤ 0.05"),
    ),
    "suite": (
        ("`make_test_s` (the default suite, `make test`, as `.ci/run` runs it on a clean clone)",
         ("make_test_s",), "≤ 1200 s (20 min on 2 cores)"),
        ("`make_test_passed` / `make_test_skipped` (the counts pytest printed in that run)",
         ("make_test_passed", "make_test_skipped"), "–"),
    ),
}


#: tables laid out otherwise: name -> (header cells, rows of cell templates); ``{figure}`` in a cell
#: is that figure's value and unit; a last column "recorded" names where the row's figures come from
GRIDS = {
    "fresh_clone": (
        ("from a fresh clone", "installs", "venv size", "install + build wall time (loaded machine)"),
        (("`make demo` (runtime)", "`requirements.txt`", "{install_venv_mb_runtime}",
          "{install_total_s_runtime} (pip {install_pip_s_runtime} + colcon {install_colcon_s_runtime})"),
         ("`make test` (everything)", "`requirements-dev.txt`", "{install_venv_gb_full}",
          "{install_total_s_full} (pip {install_pip_s_full} + colcon {install_colcon_s_full})")),
    ),
    "install": (
        ("", "runtime (`make demo`, `make setup-runtime`)", "everything (`make test`, `make setup`)"),
        (("venv", "{install_venv_mb_runtime}: CasADi {install_pkg_mb_casadi}, SciPy {install_pkg_mb_scipy}, "
          "pandas {install_pkg_mb_pandas}, the ROS 2 wheels, numpy, matplotlib, Foxglove SDK",
          "{install_venv_gb_full}: + torch {install_pkg_gb_torch}, its CUDA libraries {install_pkg_gb_cuda} and "
          "triton {install_pkg_gb_triton}, do-mpc, Dask, rosbags, pytest, ruff"),
         ("pip install", "{install_pip_s_runtime}", "{install_pip_s_full}"),
         ("colcon build of `ros_ws/`", "{install_colcon_s_runtime}", "{install_colcon_s_full}"),
         ("total (`make setup-runtime` / `make setup`)", "{install_total_s_runtime}", "{install_total_s_full}"),
         ("then `make demo` itself (case study 1 for NN, CQR, BLL: {demo_case_study_1_s}; the tracking "
          "comparison: {demo_tracking_s})", "{demo_s}", "–")),
    ),
}
FIGURE = re.compile(r"\{([a-z0-9_]+)\}")


def read_results(path: Path = RESULTS) -> dict:
    """{figure: row} of the results file; ValueError on another header or a figure listed twice."""
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        if tuple(reader.fieldnames or ()) != COLUMNS:
            raise ValueError(f"{path}: header {reader.fieldnames} is not {list(COLUMNS)}")
        out = {}
        for row in reader:
            if row["figure"] in out:
                raise ValueError(f"{path}: figure {row['figure']} listed twice")
            out[row["figure"]] = row
    return out


def _value(row: dict, with_unit: bool = True) -> str:
    value, unit = row["value"], row["unit"]
    if unit == "x":
        return f"{value}×"
    if unit in ("", "-") or not with_unit:
        return value
    return f"{value} {'µs' if unit == 'us' else unit}"


def _values(rows: list) -> str:
    """The values of one table row: ``a / b unit`` when they share a unit, else each with its own."""
    units = {r["unit"] for r in rows}
    if len(rows) > 1 and len(units) == 1 and not units & {"x", "-", ""}:
        return " / ".join(_value(r, with_unit=False) for r in rows) + f" {_value(rows[0]).split(' ', 1)[1]}"
    return " / ".join(_value(r) for r in rows)


def _recorded(rows: list) -> str:
    """Where the figures of one table row come from: commit, date, and the load or 'seeded'."""
    seen = []
    for r in rows:
        how = "seeded" if r["source"].startswith("seeded") else \
            "`.ci/run`" if r["source"].startswith(".ci/run") else "`sfc bench`"
        load = f", load {r['load_avg']}" if r["load_avg"] else ""
        text = f"{r['commit']} {r['date'][:10]} ({how}{load})"
        if text not in seen:
            seen.append(text)
    return "; ".join(seen)


def _render_grid(name: str, results: dict) -> str:
    header, rows = GRIDS[name]
    lines = ["| " + " | ".join((*header, "recorded (commit, date)")) + " |", "|---" * (len(header) + 1) + "|"]
    for cells in rows:
        figures = [f for c in cells for f in FIGURE.findall(c)]
        missing = [f for f in figures if f not in results]
        if missing:
            raise KeyError(f"table {name}: {', '.join(missing)} not in {RESULTS.name}")
        text = [FIGURE.sub(lambda m: _value(results[m.group(1)]), c) for c in cells]
        lines.append("| " + " | ".join((*text, _recorded([results[f] for f in figures]))) + " |")
    return "\n".join(lines)


def render(name: str, results: dict) -> str:
    """The markdown table ``name`` of :data:`TABLES` or :data:`GRIDS` from the results; KeyError
    naming a figure the results lack."""
    if name in GRIDS:
        return _render_grid(name, results)
    lines = ["| figure | value | target | recorded (commit, date) |", "|---|---|---|---|"]
    for text, figures, target in TABLES[name]:
        missing = [f for f in figures if f not in results]
        if missing:
            raise KeyError(f"table {name}: {', '.join(missing)} not in {RESULTS.name}")
        rows = [results[f] for f in figures]
        lines.append(f"| {text} | {_values(rows)} | {target} | {_recorded(rows)} |")
    return "\n".join(lines)


def update(text: str, results: dict) -> str:
    """``text`` with every generated block rendered anew; ValueError on an unknown name or a block
    without its end marker."""
    out, pos = [], 0
    for m in BEGIN.finditer(text):
        if m.start() < pos:
            raise ValueError(f"figures block {m.group(1)!r} begins inside another block")
        name = m.group(1)
        if name not in TABLES and name not in GRIDS:
            raise ValueError(f"unknown figures block {name!r} (known: {', '.join([*TABLES, *GRIDS])})")
        end = text.find(END, m.end())
        if end < 0:
            raise ValueError(f"figures block {name!r} has no {END}")
        out += [text[pos:m.end()], "\n", render(name, results), "\n"]
        pos = end
    out.append(text[pos:])
    return "".join(out)


def blocks(text: str) -> list:
    """The names of the generated blocks of ``text``, in order."""
    return BEGIN.findall(text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 with a diff when README is not what the file gives")
    ap.add_argument("--readme", type=Path, default=README)
    ap.add_argument("--results", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    text = args.readme.read_text(encoding="utf-8")
    new = update(text, read_results(args.results))
    if args.check:
        if new != text:
            sys.stdout.writelines(difflib.unified_diff(text.splitlines(True), new.splitlines(True),
                                                       f"{args.readme}", f"{args.readme} from {args.results}"))
            return 1
        return 0
    if new != text:
        args.readme.write_text(new, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
