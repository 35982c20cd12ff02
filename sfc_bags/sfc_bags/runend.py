"""How a run ended, kept with its bag: ``custom_data`` entries of metadata.yaml.

The experiment API (sfc_experiments.api) writes them once the recorder has closed the bag, so a
bag read later (``sfc analyze``, another tool) says whether its run completed, was stopped by a
node's fault (which node) or was interrupted, and with which verdict:

    custom_data:
      sfc_run_end: completed | stopped | interrupted
      sfc_run_end_detail: "estimator exited with -9 at 12.3 s wall"
      sfc_run_verdict: "rejected (exit 3): ..."
      sfc_run_restarts: "mpc died (killed by SIGKILL) 12.3 s into the run, restarted at 13.3 s (restart 1)"

``sfc analyze`` prints them and refuses the control KPIs of a run that did not complete unless
``--allow-cut`` is given (KPIs over the steps it ran would pass for the run's).
"""
from __future__ import annotations

import os
from pathlib import Path

import yaml

from sfc_contract.yamlio import loads_yaml

#: the values of ``sfc_run_end``
ENDS = ("completed", "stopped", "interrupted")


def record_run_end(bag_dir, end: str, detail: str = "", verdict: str = "", restarts=()) -> bool:
    """Write how the run ended into ``bag_dir``/metadata.yaml (atomically: a temporary file
    renamed over it). False when there is no metadata.yaml to write into (the recorder was
    killed before it wrote one: ``sfc repair`` makes one). ``restarts``: one line per node the
    run restarted (``sfc_run_restarts``, joined by "; "; absent without one)."""
    if end not in ENDS:
        raise ValueError(f"run end {end!r}: one of {', '.join(ENDS)}")
    meta = Path(bag_dir) / "metadata.yaml"
    if not meta.is_file():
        return False
    doc = loads_yaml(meta.read_text(encoding="utf-8"), where=str(meta))
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        return False
    custom = dict(info.get("custom_data") or {})
    custom.update({"sfc_run_end": end, "sfc_run_end_detail": " ".join(str(detail).split()),
                   "sfc_run_verdict": " ".join(str(verdict).split())})
    if restarts:
        custom["sfc_run_restarts"] = "; ".join(" ".join(str(r).split()) for r in restarts)
    info["custom_data"] = custom
    tmp = meta.with_suffix(".yaml.tmp")
    try:
        tmp.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
        os.replace(tmp, meta)
    except OSError:
        tmp.unlink(missing_ok=True)          # a full disk: the old metadata.yaml stays as it was
        raise
    return True
