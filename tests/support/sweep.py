"""`sfc sweep --case-study 2` as the tests call it: the command, its results.csv and sweep.json."""
from __future__ import annotations

import csv
import json
import os
import subprocess

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SFC = os.path.join(ROOT, "bin", "sfc")


def sweep(out_dir, *extra, timeout=300, check=None):
    cmd = [SFC, "sweep", "--case-study", "2", "--out-dir", str(out_dir), "--no-progress", *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if check is not None:
        assert proc.returncode == check, f"exit {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


def rows_of(out_dir) -> list:
    with open(os.path.join(out_dir, "results.csv"), newline="") as fh:
        return list(csv.DictReader(fh))


def stats_of(out_dir) -> dict:
    with open(os.path.join(out_dir, "sweep.json")) as fh:
        return json.load(fh)
