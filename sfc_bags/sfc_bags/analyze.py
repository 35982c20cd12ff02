"""Bag -> tidy tables (one CSV per topic), PNG figures and a printed summary.

No ROS import: messages are decoded with the definitions stored in the bag.

Tables: ``<out>/tables/<topic with / -> __>.csv``, one row per message, columns ``t_s`` (log time
relative to the bag start [s]), ``log_time_ns``, then the fields flattened: nested messages joined
with ``_`` (``header_frame_id``), builtin_interfaces/Time fields as float seconds (``header_stamp``
[s]), numeric arrays of constant length expanded to ``name_0 ... name_{n-1}``, anything else (string
arrays, arrays of messages, ragged arrays) as a JSON string.  Parquet instead of CSV when pyarrow is
importable and ``fmt="parquet"``.

Figures (only those whose data is in the bag), x axis simulated time [min] from header stamps:
``outlet_d_quantiles.png`` (d10/d50/d90 [um] with the d90 limit), ``temperatures_concentration.png``,
``flows.png`` (setpoint and applied flows [mL/min]), ``w_cryst.png``, ``mpc_solve_times.png``.

Control KPIs (violation share, stage cost, solve times, fallbacks) are the experiment layer's:
``sfc_experiments.kpi`` computes them from the tables of :func:`load_tables`, and ``sfc analyze`` prints them
beside this summary when the bag holds MPC diagnostics.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sfc_contract import topics
from sfc_contract.scenario import Scenario
from sfc_contract.topics import APPLIED_SETPOINT as APPLIED
from sfc_contract.topics import FEED, OUTLET, SETPOINT
from sfc_contract.topics import MPC_DIAGNOSTICS as DIAG
from sfc_contract.topics import NARX_STATE as NARX
from sfc_contract.units import M3S_PER_ML_MIN

from .reader import BagError, BagReader, open_bag

#: the d90 limit drawn when the bag's MPC diagnostics do not give one (the scenarios' default)
D90_LIMIT_DEFAULT_M = Scenario.d90_max_m

EXPECTED_TYPES = {
    OUTLET: "sfc_interfaces/msg/OutletMeasurement",
    FEED: "sfc_interfaces/msg/FeedCondition",
    SETPOINT: "sfc_interfaces/msg/FlowSetpoint",
    APPLIED: "sfc_interfaces/msg/FlowSetpoint",
    DIAG: "sfc_interfaces/msg/MpcDiagnostics",
    NARX: "sfc_interfaces/msg/NarxState",
    topics.PSD: "sfc_interfaces/msg/ParticleSizeDistribution",
    topics.CLOCK: "rosgraph_msgs/msg/Clock",
}


def _is_time(v) -> bool:
    return getattr(v, "_type", "") in ("builtin_interfaces/Time", "builtin_interfaces/Duration",
                                       "builtin_interfaces/msg/Time",
                                       "builtin_interfaces/msg/Duration")


def _to_jsonable(v):
    if hasattr(v, "__slots__") and hasattr(v, "_type"):
        if _is_time(v):
            return v.sec + v.nanosec * 1e-9
        return {k: _to_jsonable(getattr(v, k)) for k in v.__slots__}
    if isinstance(v, (list, tuple)):
        return [_to_jsonable(x) for x in v]
    if isinstance(v, (bytes, bytearray)):
        return list(v)
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v


def flatten(obj, prefix: str = "") -> dict:
    """A decoded message -> {column: scalar or list or json-able}. Arrays are left as lists."""
    out = {}
    for name in obj.__slots__:
        v = getattr(obj, name)
        key = f"{prefix}{name}"
        if _is_time(v):
            out[key] = v.sec + v.nanosec * 1e-9
        elif hasattr(v, "__slots__") and hasattr(v, "_type"):
            out.update(flatten(v, key + "_"))
        elif isinstance(v, (bytes, bytearray)):
            out[key] = list(v)
        elif isinstance(v, (list, tuple)):
            out[key] = [_to_jsonable(x) for x in v]
        else:
            out[key] = v
    return out


def topic_table(reader: BagReader, topic: str, keep=None):
    """pandas DataFrame of one topic (see module docstring); ``keep(topic, message)``: only the
    messages it is true for (called in bag order; e.g. the authenticated ones, sfc_experiments.authenticated)."""
    import pandas as pd
    start = reader.start_ns or 0
    rows = []
    for m, obj in reader.decoded([topic]):
        if keep is not None and not keep(topic, obj):
            continue
        row = {"t_s": (m.log_time_ns - start) / 1e9, "log_time_ns": m.log_time_ns}
        row.update(flatten(obj))
        rows.append(row)
    df = pd.DataFrame(rows)
    if df.empty:
        return df
    for col in list(df.columns):
        vals = df[col].tolist()
        if not any(isinstance(v, list) for v in vals):
            continue
        lens = {len(v) for v in vals if isinstance(v, list)}
        numeric = all(isinstance(x, (int, float, bool)) for v in vals for x in v)
        if len(lens) == 1 and numeric and 0 < next(iter(lens)) <= 256:
            n = next(iter(lens))
            arr = np.array(vals, dtype=float)
            expanded = pd.DataFrame(arr, columns=[f"{col}_{i}" for i in range(n)], index=df.index)
            pos = df.columns.get_loc(col)
            df = pd.concat([df.iloc[:, :pos], expanded, df.iloc[:, pos + 1:]], axis=1)
        else:
            df[col] = [json.dumps(v) for v in vals]
    return df


def table_name(topic: str) -> str:
    return topic.strip("/").replace("/", "__") or "root"


def tables(reader: BagReader, only=None, keep=None) -> dict:
    """topic -> DataFrame for every topic with messages (or only the named ones); ``keep``: see
    :func:`topic_table`."""
    return {t: topic_table(reader, t, keep) for t in sorted(reader.topics)
            if reader.topics[t].count and (only is None or t in only)}


def load_tables(bag, only=None, keep=None) -> dict:
    """The tables of a bag (every topic, or ``only`` these; ``keep``: see :func:`topic_table`)
    without writing anything. Raises BagError (also for a contract topic of the wrong type)."""
    reader = open_bag(bag)
    check_types(reader)
    return tables(reader, only, keep)


def write_tables(tabs: dict, out_dir: Path, fmt: str = "csv") -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for topic, df in tabs.items():
        if fmt == "parquet":
            p = out_dir / f"{table_name(topic)}.parquet"
            df.to_parquet(p, index=False)
        else:
            p = out_dir / f"{table_name(topic)}.csv"
            df.to_csv(p, index=False)
        paths.append(p)
    return paths


def check_types(reader: BagReader) -> None:
    """The contract topics must carry the contract types (else: wrong-schema BagError)."""
    for topic, expected in EXPECTED_TYPES.items():
        info = reader.topics.get(topic)
        if info is not None and info.type != expected:
            raise BagError(reader.path, f"wrong schema: topic {topic} has type {info.type}, "
                                        f"expected {expected}")


# ------------------------------------------------------------------------ summary
@dataclass
class Summary:
    path: str
    duration_s: float
    message_count: int
    complete: bool
    problem: str
    topics: list = field(default_factory=list)   # (name, type, count, rate_hz)
    out_dir: str = ""

    def lines(self) -> list[str]:
        out = [f"bag: {self.path}",
               f"state: {'complete' if self.complete else 'TRUNCATED - ' + self.problem}",
               f"duration: {self.duration_s:.3f} s (log time), messages: {self.message_count}",
               "topics:"]
        w = max([len(t[0]) for t in self.topics] + [5])
        for name, typ, count, rate in self.topics:
            out.append(f"  {name:<{w}}  {count:>7d} msgs  {rate:>9.3f} Hz  {typ}")
        return out

    def has_topic(self, name: str) -> bool:
        return any(t[0] == name and t[2] > 0 for t in self.topics)


def summarize(reader: BagReader) -> Summary:
    dur = reader.duration_ns / 1e9
    rows = []
    for name in sorted(reader.topics):
        t = reader.topics[name]
        rate = (t.count - 1) / dur if dur > 0 and t.count > 1 else 0.0
        rows.append((name, t.type, t.count, rate))
    return Summary(str(reader.bag_dir or reader.path), dur, reader.message_count, reader.complete,
                   reader.problem, rows)


# ------------------------------------------------------------------------ figures
def _time_min(df):
    col = "header_stamp" if "header_stamp" in df else "t_s"
    return df[col].to_numpy(dtype=float) / 60.0, ("simulated time [min]" if col == "header_stamp"
                                                  else "log time [min]")


def figures(tabs: dict, out_dir: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    made = []

    def save(fig, name):
        p = out_dir / name
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        made.append(p)

    outlet = tabs.get(OUTLET)
    diag = tabs.get(DIAG)
    if outlet is not None and not outlet.empty:
        t, xl = _time_min(outlet)
        lim = D90_LIMIT_DEFAULT_M
        if diag is not None and not diag.empty and "d90_max_m" in diag:
            lim = float(np.nanmax(diag["d90_max_m"])) or lim
        fig, ax = plt.subplots(figsize=(8, 4))
        for col, lab in (("d10_m", "d10"), ("d50_m", "d50"), ("d90_m", "d90")):
            ax.plot(t, outlet[col] * 1e6, label=lab, lw=1.2)
        ax.axhline(lim * 1e6, color="r", ls="--", lw=1, label=f"d90 limit {lim * 1e6:.0f} um")
        ax.set_xlabel(xl)
        ax.set_ylabel("size [um]")
        ax.set_title("outlet particle size quantiles")
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
        save(fig, "outlet_d_quantiles.png")

        fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
        a1.plot(t, outlet["t_pm_k"], label="T_PM")
        a1.plot(t, outlet["t_tm_k"], label="T_TM")
        a1.set_ylabel("temperature [K]")
        a1.legend(fontsize=8)
        a1.grid(alpha=0.3)
        a2.plot(t, outlet["c_pm_kgkg"], color="k")
        a2.set_ylabel("c [kg/kg]")
        a2.set_xlabel(xl)
        a2.grid(alpha=0.3)
        a1.set_title("outlet temperatures and concentration")
        save(fig, "temperatures_concentration.png")

    sp = tabs.get(SETPOINT)
    applied = tabs.get(APPLIED)
    if (sp is not None and not sp.empty) or (applied is not None and not applied.empty):
        fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
        for ax, col, lab in zip(axes, ("q_pm_m3s", "q_air_m3s", "q_tm_m3s"),
                                ("Q_PM", "Q_air", "Q_TM")):
            if applied is not None and not applied.empty:
                t, xl = _time_min(applied)
                ax.step(t, applied[col] / M3S_PER_ML_MIN, where="post", label="applied by the plant")
            if sp is not None and not sp.empty:
                t, xl = _time_min(sp)
                ax.step(t, sp[col] / M3S_PER_ML_MIN, where="post", ls="--", label="setpoint")
            ax.set_ylabel(f"{lab} [mL/min]")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        axes[-1].set_xlabel(xl)
        axes[0].set_title("flows")
        save(fig, "flows.png")

    feed = tabs.get(FEED)
    narx = tabs.get(NARX)
    if (feed is not None and not feed.empty) or (narx is not None and not narx.empty):
        fig, ax = plt.subplots(figsize=(8, 3))
        if narx is not None and not narx.empty and "w_cryst" in narx:
            t, xl = _time_min(narx)
            ax.step(t, narx["w_cryst"], where="post", label="estimator")
        if feed is not None and not feed.empty:
            t, xl = _time_min(feed)
            tt = np.append(t, max(t[-1], ax.get_xlim()[1]) if narx is not None else t[-1])
            ax.step(tt, np.append(feed["w_cryst"], feed["w_cryst"].iloc[-1]), where="post",
                    ls="--", label="feed")
        ax.set_xlabel(xl)
        ax.set_ylabel("w_cryst [-]")
        ax.set_title("seed crystal mass fraction")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        save(fig, "w_cryst.png")

    if diag is not None and not diag.empty:
        t, xl = _time_min(diag)
        fig, ax = plt.subplots(figsize=(8, 3))
        ok = diag["success"].astype(bool).to_numpy()
        ax.plot(t, diag["solve_time_s"], "-", color="0.6", lw=0.8)
        ax.plot(t[ok], diag["solve_time_s"][ok], "o", ms=3, label="converged")
        if (~ok).any():
            ax.plot(t[~ok], diag["solve_time_s"][~ok], "rx", ms=5, label="failed / fallback")
        ax.axhline(float(diag["solve_time_s"].mean()), color="k", ls=":", lw=1, label="mean")
        ax.set_xlabel(xl)
        ax.set_ylabel("solve time [s]")
        ax.set_title("MPC solve wall time")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        save(fig, "mpc_solve_times.png")
    return made


def is_analysis(path: Path) -> bool:
    """An earlier analysis (``summary.json`` of :func:`analyze`): derived from the bag, so a new
    analysis may replace it without ``--force``."""
    return (Path(path) / "summary.json").is_file()


def analyze(bag, out_dir=None, fmt: str = "csv", make_figures: bool = True,
            strict: bool = False, force: bool = False,
            extra=None) -> tuple[Summary, list[Path], list[Path]]:
    """Full analysis; returns (summary, table paths, figure paths). Raises BagError.

    The analysis is built in a temporary directory beside ``out_dir`` (default
    ``<bag>/analysis``) and renamed into place at the end: a failure (disk full, read-only
    directory, Ctrl-C) leaves the previous state. An existing ``out_dir`` is replaced if it is an
    earlier analysis (:func:`is_analysis`) or with ``force``, else refused (OutputError).
    ``extra(summary, tmp_dir)`` may write further files into the analysis before it is renamed
    (the experiment layer's kpis.json)."""
    from sfc_contract.outputs import staged_directory

    reader = open_bag(bag)
    base = Path(out_dir) if out_dir is not None else \
        (reader.bag_dir or reader.path.parent) / "analysis"
    with staged_directory(base, force=force, replaceable=is_analysis) as tmp:
        summ, tpaths, fpaths = _analyze(reader, tmp, fmt, make_figures, strict)
        if extra is not None:
            extra(summ, tmp)
    summ.out_dir = str(base)
    moved = [base / p.relative_to(tmp) for p in tpaths], [base / p.relative_to(tmp) for p in fpaths]
    return summ, moved[0], moved[1]


def _analyze(reader, base: Path, fmt: str, make_figures: bool,
             strict: bool) -> tuple[Summary, list[Path], list[Path]]:
    if strict and reader.truncated:
        raise BagError(reader.path, reader.problem)
    check_types(reader)
    if fmt == "parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise ValueError("fmt='parquet' needs pyarrow, which is not installed; use csv") from None
    tabs = tables(reader)
    summ = summarize(reader)
    summ.out_dir = str(base)
    tpaths = write_tables(tabs, base / "tables", fmt)
    fpaths = figures(tabs, base / "figures") if make_figures else []
    (base / "summary.txt").write_text("\n".join(summ.lines()) + "\n", encoding="utf-8")
    (base / "summary.json").write_text(json.dumps({
        "path": summ.path, "duration_s": summ.duration_s, "message_count": summ.message_count,
        "complete": summ.complete, "problem": summ.problem,
        "topics": [dict(name=a, type=b, count=c, rate_hz=d) for a, b, c, d in summ.topics]},
        indent=2), encoding="utf-8")
    return summ, tpaths, fpaths
