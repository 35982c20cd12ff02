"""The results of a case-study-2 sweep: results.csv (one row per closed loop), the median /
quartile table and the Figure-8 boxplots."""
from __future__ import annotations

import csv
import math
from typing import List

import numpy as np

from sfc_contract.outputs import atomic_file

COLOURS = {"nn": "tab:red", "cqr": "tab:green", "bll": "tab:blue"}


COLUMNS = ("size", "replica", "model", "status", "violation_share", "avg_relative_violation", "avg_stage_cost",
           "solve_time_mean_s", "solve_time_max_s", "fallbacks", "failed_solves", "applied_hold_steps", "steps",
           "warmup_steps",
           "test_mse_scaled", "coverage_pct",
           # seeds and provenance
           "dataset_seed", "model_seed", "plant_seed", "split_seed", "n_narx_samples", "runner",
           # timings [s wall] and where
           "generate_wall_s", "train_wall_s", "run_wall_s", "generate_worker", "train_worker", "run_worker",
           # the artifacts (store-relative) and content keys
           "dataset", "artifact", "run_artifact", "dataset_key", "model_key", "run_key", "error")


def _nan(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def make_rows(p: dict, done: dict, errors: dict) -> List[dict]:
    rows = []
    for (size, r, kind), rspec in p["run"].items():
        g = done["generate"].get((size, r), {})
        m = done["train"].get((size, r, kind), {})
        run = done["run"].get((size, r, kind), {})
        k = run.get("kpis", {})
        err = errors.get(("run", size, r, kind)) or errors.get(("train", size, r, kind)) \
            or errors.get(("generate", size, r, ""))
        row = {"size": size, "replica": r, "model": kind, "status": "ok" if run and not err else "failed",
               **{c: k.get(c, math.nan) for c in ("violation_share", "avg_relative_violation", "avg_stage_cost",
                                                  "solve_time_mean_s", "solve_time_max_s")},
               **{c: k.get(c, "") for c in ("fallbacks", "failed_solves", "applied_hold_steps", "steps",
                                            "warmup_steps")},
               "test_mse_scaled": m.get("test_mse_scaled", math.nan), "coverage_pct": m.get("coverage_pct", math.nan),
               "dataset_seed": rspec["dataset_seed"], "model_seed": rspec["model_seed"],
               "plant_seed": rspec["plant_seed"], "split_seed": p["train_options"]["split_seed"],
               "n_narx_samples": g.get("n_narx_samples", ""), "runner": p["runner"],
               "generate_wall_s": g.get("wall_s", math.nan), "train_wall_s": m.get("wall_s", math.nan),
               "run_wall_s": run.get("wall_s", math.nan), "generate_worker": g.get("worker", ""),
               "train_worker": m.get("worker", ""), "run_worker": run.get("worker", ""),
               "dataset": g.get("path", ""), "artifact": m.get("path", ""),
               "run_artifact": run.get("series", run.get("bag", "")), "dataset_key": g.get("key", ""),
               "model_key": m.get("key", ""), "run_key": run.get("key", ""), "error": err or ""}
        if err:
            row["status"] = "failed"
        rows.append(row)
    return rows


def write_csv(path: str, rows: List[dict]) -> None:
    with atomic_file(path, force=True) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)


def _vals(rows, size, model, key, scale=1.0) -> np.ndarray:
    v = np.array([scale * _nan(r[key]) for r in rows
                  if r["size"] == size and r["model"] == model and r["status"] == "ok"], dtype=float)
    return v[np.isfinite(v)]


def format_table(rows: List[dict], sizes: list, models: list, datasets: int) -> str:
    """Median [first quartile, third quartile] over the datasets per size and model."""
    blocks = (("steps violating d90 [%]", "violation_share", 100.0, "{:.1f}"),
              ("closed-loop cost per step", "avg_stage_cost", 1.0, "{:.2f}"),
              ("avg relative d90 violation [%]", "avg_relative_violation", 100.0, "{:.2f}"),
              ("avg solve time [ms]", "solve_time_mean_s", 1e3, "{:.0f}"),
              ("test scaled MSE", "test_mse_scaled", 1.0, "{:.3f}"))
    n_ok = sum(r["status"] == "ok" for r in rows)
    lines = [f"case study 2: median [quartiles] over {datasets} dataset(s) per size and model; "
             f"{n_ok} of {len(rows)} runs ok"]
    for label, key, scale, fmt in blocks:
        cells = {}
        for s in sizes:
            for m in models:
                v = _vals(rows, s, m, key, scale)
                if v.size == 0:
                    cells[(s, m)] = "-"
                else:
                    q1, med, q3 = np.percentile(v, [25, 50, 75])
                    cells[(s, m)] = f"{fmt.format(med)} [{fmt.format(q1)}, {fmt.format(q3)}]"
        w = max([len(c) for c in cells.values()] + [7])
        lines += ["", label, f"{'samples':>8} | " + " | ".join(f"{m.upper():^{w}}" for m in models),
                  "-" * (11 + (w + 3) * len(models))]
        for s in sizes:
            lines.append(f"{s:>8} | " + " | ".join(f"{cells[(s, m)]:>{w}}" for m in models))
    fb = sum(int(r["fallbacks"] or 0) for r in rows if r["status"] == "ok")
    lines.append("")
    lines.append(f"fallback setpoints over all runs: {fb}; cost = -1e5 d50[m] - 1e3 mdot_PM[kg/s] "
                 "+ 1e2 mdot_TM[kg/s] per step (no soft-constraint or move penalty)")
    failed = [r for r in rows if r["status"] != "ok"]
    for r in failed:
        lines.append(f"FAILED n={r['size']} dataset {r['replica']} {r['model'].upper()} (dataset seed "
                     f"{r['dataset_seed']}, model seed {r['model_seed']}, plant seed {r['plant_seed']}): {r['error']}")
    return "\n".join(lines)


def plot(path: str, rows: List[dict], sizes: list, models: list, datasets: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    fig, axes = plt.subplots(2, 1, figsize=(max(7.0, 0.55 * len(sizes) * len(models) + 2), 7.5), sharex=True)
    width = 0.8 / len(models)
    for ax, key, scale, label in ((axes[0], "violation_share", 100.0, "steps violating d90 [%]"),
                                  (axes[1], "avg_stage_cost", 1.0, "closed-loop cost per step")):
        for j, m in enumerate(models):
            data = [_vals(rows, s, m, key, scale) for s in sizes]
            pos = [i + (j - (len(models) - 1) / 2) * width for i in range(len(sizes))]
            keep = [(q, d) for q, d in zip(pos, data) if d.size]
            if not keep:
                continue
            bp = ax.boxplot([d for _, d in keep], positions=[q for q, _ in keep], widths=width * 0.85,
                            patch_artist=True, whis=1.5, manage_ticks=False)
            for box in bp["boxes"]:
                box.set_facecolor(COLOURS.get(m, "grey"))
                box.set_alpha(0.55)
            for med in bp["medians"]:
                med.set_color("black")
            if datasets <= 12:
                for q, d in keep:
                    ax.plot(np.full(d.size, q), d, "o", ms=2.5, color=COLOURS.get(m, "grey"), mec="black", mew=0.3)
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    axes[1].set_xlim(-0.6, len(sizes) - 0.4)
    axes[1].set_xticks(range(len(sizes)))
    axes[1].set_xticklabels([str(s) for s in sizes], rotation=45 if len(sizes) > 8 else 0)
    axes[1].set_xlabel("training data set size [NARX samples]")
    axes[0].legend(handles=[Patch(facecolor=COLOURS.get(m, "grey"), alpha=0.55, label=m.upper()) for m in models],
                   loc="upper right")
    axes[0].set_title(f"case study 2 (Figure 8): MPC vs training-set size, {datasets} dataset(s) per size",
                      fontsize=10)
    fig.tight_layout()
    try:
        with atomic_file(path, force=True, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=120)
    finally:
        plt.close(fig)


def write_text(path: str, text: str) -> None:
    """Write ``path`` whole (replacing it): a reader sees the old file or all of the new one."""
    with atomic_file(path, force=True) as tmp:
        tmp.write_text(text, encoding="utf-8")
