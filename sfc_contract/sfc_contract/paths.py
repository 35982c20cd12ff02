"""Where the project's files are: the source checkout when running from one, else the ament index.

Every package finds the shipped models, the bringup files and the run directory through here, so
no module computes a repository root of its own.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

#: source directory of each package inside the repository: its name (bags/ holds run data only)
SOURCE_DIRS = {
    "sfc_interfaces": "sfc_interfaces",
    "sfc_contract": "sfc_contract",
    "sfc_ros": "sfc_ros",
    "sfc_plant": "sfc_plant",
    "sfc_estimator": "sfc_estimator",
    "sfc_mpc_node": "sfc_mpc_node",
    "sfc_training": "sfc_training",
    "sfc_bags": "sfc_bags",
    "sfc_bringup": "sfc_bringup",
    "sfc_testing": "sfc_testing",
    "sfc_foxglove": "sfc_foxglove",
    "sfc_pid_controller": "sfc_pid_controller",
}


def source_root() -> Optional[Path]:
    """The repository checkout this module runs from, or None for an installed copy."""
    root = Path(os.path.realpath(__file__)).parents[2]
    if (root / "sfc_contract" / "package.xml").is_file() and (root / "sfc_bringup").is_dir():
        return root
    return None


def share_dir(package: str) -> Path:
    """The package's files: its source directory in a checkout, else ``share/<package>`` on the
    ament prefix path. Raises FileNotFoundError naming the package when neither exists."""
    root = source_root()
    if root is not None and package in SOURCE_DIRS and (root / SOURCE_DIRS[package]).is_dir():
        return root / SOURCE_DIRS[package]
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        candidate = Path(prefix) / "share" / package
        if (candidate / "package.xml").is_file():
            return candidate
    raise FileNotFoundError(f"package {package} not found in the source tree nor on AMENT_PREFIX_PATH")


def models_dir() -> Path:
    """The shipped surrogate artifacts (sfc_mpc_node/models)."""
    return share_dir("sfc_mpc_node") / "models"


def model_path(kind: str) -> Path:
    """The shipped artifact of a surrogate kind (nn, cqr, bll)."""
    return models_dir() / f"{kind}.json"


def bringup_file(*parts: str) -> Path:
    """A file of the bringup package, e.g. ``bringup_file("config", "mpc.yaml")``."""
    return share_dir("sfc_bringup").joinpath(*parts)


def runs_dir() -> Path:
    """Where runs are recorded by default: bags/runs of the checkout, else ./bags/runs."""
    root = source_root()
    return (root if root is not None else Path.cwd()) / "bags" / "runs"
