"""``sfc simulate``: run an open-loop input schedule through the simulator and write the outlet.

Input CSV (header required, extra columns refused)::

    time_s,q_pm_m3s,q_air_m3s,q_tm_m3s,w_cryst,c_in_kgkg,t_pm_in_k,t_tm_in_k

Piecewise constant: the row with the largest ``time_s <= t`` applies at plant time t; the first row
must be at time 0 and times must increase strictly. Input changes take effect at the first plant
step boundary (multiple of dt) at or after their time. The run lasts ``--duration`` seconds
(default: the last row's time plus one sample time).

Output CSV: one row per sample time t_k = k * sample_time, k = 0..K, with the outlet measured at
t_k and the inputs applied during [t_k, t_k+1) (the NARX convention of docs/architecture.md; the
last row repeats the last inputs): ``time_s,t_pm_k,t_tm_k,c_pm_kgkg,d10_m,d50_m,d90_m,
particle_count,q_pm_m3s,q_air_m3s,q_tm_m3s,w_cryst,c_in_kgkg,t_pm_in_k,t_tm_in_k``.

``--steady-state`` first runs the simulator to steady state under the first row's inputs (time is
then reset to 0 in the output); ``--state FILE`` starts from a saved state instead;
``--save-state FILE`` writes the final state.

Outputs are written under a temporary name beside them and renamed at the end: an existing output
is replaced only with ``--force``, and a failed or interrupted run (disk full, Ctrl-C) leaves
nothing at the output paths. Problems give one line naming the file and exit code 2.
"""
from __future__ import annotations

import argparse
import bisect
import csv
import math
import sys
from typing import List, Optional

from sfc_contract import argtypes
from sfc_contract.narx import OUTPUT_NAMES, SAMPLE_TIME_S, WIRE_FLOW_NAMES
from sfc_contract.outputs import OutputError, atomic_file, check_new_file

from .params import PlantInputs, PlantParams
from .simulator import Simulator

#: the PlantInputs fields, flows in wire order
INPUT_COLUMNS = ["time_s", *WIRE_FLOW_NAMES, "w_cryst", "c_in_kgkg", "t_pm_in_k", "t_tm_in_k"]
OUTPUT_COLUMNS = ["time_s", *OUTPUT_NAMES, "particle_count"] + INPUT_COLUMNS[1:]


class InputError(ValueError):
    pass


#: the latest time a schedule or --duration may reach [s] (116 days: a bound, so that a typo such as
#: 1e300 is one line instead of a simulation without end)
MAX_TIME_S = 1e7


def s_time(row, col) -> str:
    return row[col["time_s"]].strip()[:40]


def read_schedule(path: str):
    """Return (times, [PlantInputs]) from the CSV file; InputError with file:line on bad content."""
    try:
        fh = open(path, newline="", encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot open ({exc.strerror})") from None
    try:
        with fh:
            return _read_rows(csv.reader(fh), path)
    except UnicodeDecodeError:
        raise InputError(f"{path}: not UTF-8 text (expected a CSV schedule with header "
                         f"{','.join(INPUT_COLUMNS)})") from None
    except csv.Error as exc:
        raise InputError(f"{path}: not a CSV schedule ({exc})") from None


def _read_rows(reader, path: str):
    """The header and rows of a schedule CSV (see read_schedule)."""
    try:
        header = next(reader)
    except StopIteration:
        raise InputError(f"{path}: empty file, expected header {','.join(INPUT_COLUMNS)}") from None
    header = [h.strip() for h in header]
    missing = [c for c in INPUT_COLUMNS if c not in header]
    extra = [c for c in header if c not in INPUT_COLUMNS]
    if missing or extra:
        raise InputError(f"{path}:1: bad header; missing columns {missing}, unknown columns {extra}; "
                         f"expected {','.join(INPUT_COLUMNS)}")
    col = {c: header.index(c) for c in INPUT_COLUMNS}
    times: List[float] = []
    inputs: List[PlantInputs] = []
    for lineno, row in enumerate(reader, start=2):
        if not row or all(not x.strip() for x in row):
            continue
        if len(row) != len(header):
            raise InputError(f"{path}:{lineno}: {len(row)} fields, expected {len(header)}")
        vals = {}
        for c in INPUT_COLUMNS:
            s = row[col[c]].strip()
            try:
                v = float(s)
            except ValueError:
                raise InputError(f"{path}:{lineno}: column {c} = {s!r} is not a number") from None
            if not math.isfinite(v):
                raise InputError(f"{path}:{lineno}: column {c} = {s!r} is not finite")
            vals[c] = v
        t = vals.pop("time_s")
        if t > MAX_TIME_S:
            raise InputError(f"{path}:{lineno}: time_s = {s_time(row, col)} is beyond {MAX_TIME_S:g} s "
                             "(the longest schedule simulated)")
        if times and t <= times[-1]:
            raise InputError(f"{path}:{lineno}: time_s = {t} does not increase (previous {times[-1]})")
        if not times and t != 0.0:
            raise InputError(f"{path}:{lineno}: the first row must be at time_s = 0, got {t}")
        try:
            inputs.append(PlantInputs(**vals))
        except ValueError as exc:
            raise InputError(f"{path}:{lineno}: {exc}") from None
        times.append(t)
    if not times:
        raise InputError(f"{path}: no data rows")
    return times, inputs


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="sfc simulate", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Columns of the input CSV: " + ",".join(INPUT_COLUMNS))
    ap.add_argument("--inputs", required=True, help="input schedule CSV (SI units)")
    ap.add_argument("--output", required=True, help="output CSV of the outlet trajectory")
    ap.add_argument("--sample-time", type=argtypes.positive_float, default=SAMPLE_TIME_S,
                    help=f"output sample time [s] (default {SAMPLE_TIME_S:g})")
    ap.add_argument("--seed", type=argtypes.seed, default=0, help="random seed (default 0)")
    ap.add_argument("--params", default=None, help="parameter YAML (default: built-in defaults)")
    ap.add_argument("--duration", type=argtypes.positive_float, default=None,
                    help="simulated time [s] (default: last row time + one sample time)")
    ap.add_argument("--steady-state", action="store_true",
                    help="start from steady state under the first row's inputs")
    ap.add_argument("--state", default=None, help="start from this saved simulator state")
    ap.add_argument("--save-state", default=None,
                    help="write the final simulator state here (an .npz archive, no pickle)")
    ap.add_argument("--force", action="store_true", help="replace existing output files")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


def main(argv: Optional[List[str]] = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        check_new_file(args.output, args.force)
        if args.save_state:
            check_new_file(args.save_state, args.force)
        params = PlantParams.from_yaml(args.params) if args.params else PlantParams()
        times, inputs = read_schedule(args.inputs)
        dt = params.dt_s
        ts = args.sample_time
        if not math.isfinite(ts) or ts <= 0:
            raise InputError(f"--sample-time {ts}: must be > 0")
        n_per_sample = int(round(ts / dt))
        if n_per_sample < 1 or abs(n_per_sample * dt - ts) > 1e-9 * ts:
            raise InputError(f"--sample-time {ts}: must be a positive multiple of the plant step dt = {dt} s")
        duration = args.duration if args.duration is not None else times[-1] + ts
        if not math.isfinite(duration) or duration <= 0:
            raise InputError(f"--duration {duration}: must be > 0")
        if duration > MAX_TIME_S + ts:
            raise InputError(f"--duration {duration:g}: beyond {MAX_TIME_S:g} s (the longest run simulated)")
        n_samples = int(math.floor(duration / ts + 1e-9))
        if n_samples < 1:
            raise InputError(f"--duration {duration}: shorter than one sample time ({ts} s)")
        if args.state:
            sim = Simulator.load_state(args.state)
            if sim.params.to_dict() != params.to_dict() and args.params:
                raise InputError(f"--state {args.state}: its parameters differ from --params {args.params}")
            params = sim.params
        else:
            sim = Simulator(params, seed=args.seed)
        if args.steady_state:
            _, ok = sim.run_to_steady_state(inputs[0])
            if not ok:
                print("sfc simulate: warning: steady state not reached within the time limit", file=sys.stderr)
    except InputError as exc:
        print(f"sfc simulate: error: {exc}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as exc:
        print(f"sfc simulate: error: {exc}", file=sys.stderr)
        return 2

    total_steps = n_samples * n_per_sample
    bar = None
    if not args.no_progress and total_steps > 2000:
        try:
            from tqdm import tqdm
            bar = tqdm(total=n_samples, unit="sample", desc="sfc simulate", file=sys.stderr)
        except ImportError:  # pragma: no cover
            bar = None

    def row_at(t_rel: float) -> int:
        # the last row with time_s <= t (input changes take effect at step boundaries)
        return bisect.bisect_right(times, t_rel + 1e-9 * max(1.0, t_rel)) - 1

    try:
        with atomic_file(args.output, args.force) as tmp, \
                open(tmp, "w", newline="", encoding="utf-8") as fo:
            w = csv.writer(fo)
            w.writerow(OUTPUT_COLUMNS)
            out = sim.outlet()
            for k in range(n_samples + 1):
                t_rel = k * ts
                u_k = inputs[row_at(t_rel)]
                w.writerow([f"{t_rel:.12g}"] + [repr(getattr(out, n)) for n in OUTPUT_NAMES]
                           + [out.particle_count] + [repr(getattr(u_k, c)) for c in INPUT_COLUMNS[1:]])
                if k == n_samples:
                    break
                # advance one sample, splitting at step boundaries where the inputs change
                s = 0
                while s < n_per_sample:
                    r = row_at(t_rel + s * dt)
                    e = s + 1
                    while e < n_per_sample and row_at(t_rel + e * dt) == r:
                        e += 1
                    out = sim.advance(inputs[r], (e - s) * dt)
                    s = e
                if bar is not None:
                    bar.update(1)
        if args.save_state:
            with atomic_file(args.save_state, args.force) as tmp:
                sim.save_state(tmp)
    except OutputError as exc:
        print(f"sfc simulate: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"sfc simulate: error: {exc.filename or args.output}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    finally:
        if bar is not None:
            bar.close()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
