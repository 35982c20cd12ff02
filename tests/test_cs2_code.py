"""Case study 2's cache keys follow the code a task can import (sfc_case_study2.digests): on a copy of the
checkout, editing a file a task imports changes that task's code digest (and so its content key),
editing a file it never imports changes nothing; a new import brings a file in."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from conftest import ROOT
from sfc_case_study2.digests import code_digests, code_files, dataset_key, task_files

KINDS = ("generate", "train", "run", "graph")


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    """The project's sources (Python packages, setup.py files, parameter files, messages)."""
    dst = tmp_path_factory.mktemp("checkout")
    root = Path(ROOT)
    tops = {init.parent.parent for init in root.glob("*/*/__init__.py")} | {root / "sfc_bringup",
                                                                         root / "sfc_interfaces"}
    keep = shutil.ignore_patterns("__pycache__", "*.json", "*.png", "*.npz", "*.mcap", "models")
    for top in sorted(tops):
        if top.name.startswith(".") or top.name in ("ros_ws", "tests"):
            continue
        shutil.copytree(top, dst / top.name, ignore=keep)
    return dst


def _edit(path: Path, line: str = "\n# edited\n") -> None:
    path.write_text(path.read_text() + line)


def _changed(before: dict, after: dict) -> set:
    return {k for k in KINDS if before[k] != after[k]}


def test_the_copy_has_the_checkout_digests(tree):
    assert code_digests(tree) == code_digests(Path(ROOT))


def test_a_digest_changes_exactly_for_the_tasks_that_import_the_file(tree):
    base = code_digests(tree)
    cases = [
        ("sfc_foxglove/sfc_foxglove/layout.py", set()),                  # no task imports it
        ("sfc_training/sfc_training/models.py", {"train"}),
        ("sfc_training/sfc_training/evaluate.py", {"train"}),           # imported inside train_main only
        ("sfc_plant/sfc_plant/plant_node.py", {"graph"}),                # a node: the graph runner only
        ("sfc_bringup/config/mpc.yaml", {"run", "graph"}),               # a parameter file the spec names
        ("sfc_plant/sfc_plant/sim/hydro.py", set(KINDS)),                # the simulator: every task
    ]
    for rel, expected in cases:
        _edit(tree / rel)
        now = code_digests(tree)
        assert _changed(base, now) == expected, rel
        base = now


def test_a_new_import_brings_the_file_in(tree):
    layout = tree / "sfc_foxglove/sfc_foxglove/layout.py"
    assert layout not in code_files("generate", tree)
    _edit(tree / "sfc_training/sfc_training/datagen.py", "\nfrom sfc_foxglove import layout  # noqa\n")
    assert layout in code_files("generate", tree)
    before = code_digests(tree)
    _edit(layout)
    assert _changed(before, code_digests(tree)) == {"generate", "train"}
    # and the content key of a dataset task follows its digest
    spec = {"size": 300, "seed": 1, "code": before["generate"]}
    assert dataset_key(spec) != dataset_key(dict(spec, code=code_digests(tree)["generate"]))


def test_function_entry_points_leave_the_other_functions_out(tree):
    gen = {p.relative_to(tree).as_posix() for p in task_files(["sfc_training.cli:generate_main"], tree)}
    assert "sfc_training/sfc_training/datagen.py" in gen
    assert "sfc_training/sfc_training/models.py" not in gen          # only train_main imports it
    with pytest.raises(ValueError, match="no module sfc_nothing"):
        task_files(["sfc_nothing.cli:main"], tree)
