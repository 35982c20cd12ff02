"""What a case-study-2 study is and what it ran on: study.json (the grid, the code digests, the git
commit; another study in the same directory is refused), versions.txt and pip-freeze.txt."""
from __future__ import annotations

import json
import os
import subprocess
import time
from typing import Dict

from sfc_case_study2.results import write_text
from sfc_case_study2.tasks import versions
from sfc_contract.outputs import atomic_file
from sfc_contract.paths import source_root
from sfc_experiments.errors import ConfigError

ROOT = str(source_root() or "")

MANIFEST = "study.json"


def git_commit() -> tuple[str, bool]:
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                                timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return commit or "unknown", bool(dirty)
    except (OSError, subprocess.SubprocessError):
        return "unknown", False


def manifest_of(p: dict, digests: Dict[str, str]) -> dict:
    commit, dirty = git_commit()
    return {"format": "sfc-case-study-2", "version": 1,
            "grid": {"sizes": p["sizes"], "datasets": p["datasets"], "models": p["models"],
                     "scenario": p["scenario"], "train_options": p["train_options"]},
            "code": {k: digests[k] for k in ("generate", "train", "run")},
            "git_commit": commit, "git_dirty": dirty,
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def write_manifest(out_dir: str, manifest: dict) -> None:
    """study.json: written once the study starts (a refused or unreachable start leaves none)."""
    with atomic_file(os.path.join(out_dir, MANIFEST), force=True) as tmp, \
            open(tmp, "w", encoding="utf-8") as fh:
        json.dump(manifest, fh, indent=1)


def check_manifest(out_dir: str, new: dict, force: bool) -> None:
    path = os.path.join(out_dir, MANIFEST)
    if not os.path.exists(path) or force:
        return
    try:
        with open(path, encoding="utf-8") as fh:
            old = json.load(fh)
        if old.get("format") != "sfc-case-study-2":
            raise ValueError("not a case-study-2 manifest")
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: unreadable study manifest ({exc}); use another --out-dir or --force") from None
    diff = [k for k in ("sizes", "datasets", "models", "scenario", "train_options")
            if old.get("grid", {}).get(k) != new["grid"][k]]
    diff += [f"code of the {k} tasks" for k in ("generate", "train", "run")
             if old.get("code", {}).get(k) != new["code"][k]]
    if diff:
        g = old.get("grid", {})
        raise ConfigError(f"{out_dir} holds another study ({', '.join(diff)} differ: it has sizes {g.get('sizes')}, "
                       f"{g.get('datasets')} dataset(s), models {g.get('models')}, commit "
                       f"{str(old.get('git_commit'))[:10]}); use another --out-dir, or --force to make it this "
                       "study (finished tasks with unchanged inputs are reused)")


def write_versions(out_dir: str, workers: Dict[str, dict], digests: Dict[str, str]) -> None:
    """versions.txt (python, numpy, casadi, torch, dask, distributed, ..., the git commit, the code
    digests; the workers' own where they differ) and pip-freeze.txt (every distribution)."""
    from importlib import metadata

    commit, dirty = git_commit()
    mine = versions()
    lines = [f"git_commit {commit}{' (working tree with uncommitted changes)' if dirty else ''}"]
    lines += [f"{k}=={v}" for k, v in mine.items()]
    lines += [f"code_digest_{k} {v}" for k, v in digests.items()]
    seen = set()
    for addr, ans in sorted(workers.items()):
        v = ans.get("versions", {})
        diff = {k: x for k, x in v.items() if mine.get(k) != x}
        tag = (ans.get("host"), tuple(sorted(diff.items())))
        if tag in seen:
            continue
        seen.add(tag)
        lines.append(f"worker {addr} on {ans.get('host')}: " + (", ".join(f"{k}=={x}" for k, x in diff.items())
                                                              or "same versions"))
    write_text(os.path.join(out_dir, "versions.txt"), "\n".join(lines) + "\n")
    freeze = sorted({f"{d.metadata['Name']}=={d.version}" for d in metadata.distributions() if d.metadata["Name"]},
                    key=str.lower)
    write_text(os.path.join(out_dir, "pip-freeze.txt"),
               f"# python {mine['python']}, git {commit}\n" + "\n".join(freeze) + "\n")
