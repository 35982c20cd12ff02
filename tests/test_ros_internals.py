"""The rclpy internals sfc uses (sfc_ros.internals): they work on the installed rclpy; if a new rclpy
changes one, the call fails with a line naming it; no other module reaches past rclpy's API."""
from __future__ import annotations

import re
from pathlib import Path

import pytest
from conftest import ROOT

from sfc_ros import internals


@pytest.mark.ros
def test_the_internal_calls_work_on_the_installed_rclpy(ros_available, ros_domain):
    assert internals.check(domain_id=ros_domain) == []


def test_a_changed_subscription_handle_is_named():
    class NoHandle:                       # what a subscription would look like without .handle
        msg_type = object

    with pytest.raises(internals.RclpyChanged) as err:
        internals.take_one(NoHandle())
    assert internals.TAKE_CALL in str(err.value) and "sfc_ros.internals.take_queued" in str(err.value)


def test_a_missing_rcl_error_is_named(monkeypatch):
    from rclpy.impl import implementation_singleton

    monkeypatch.delattr(implementation_singleton.rclpy_implementation, "RCLError", raising=True)
    with pytest.raises(internals.RclpyChanged) as err:
        internals.rcl_error()
    assert internals.RCL_ERROR_CALL in str(err.value)


def test_no_other_module_calls_the_internals():
    pattern = re.compile(r"\.take_message\(|implementation_singleton|\._rclpy\b")
    own = Path(ROOT) / "sfc_ros" / "sfc_ros" / "internals.py"
    found = []
    for path in sorted(Path(ROOT).glob("*/*/**/*.py")):
        if path == own or "tests" in path.parts or ".venv" in path.parts or "ros_ws" in path.parts:
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if pattern.search(line):
                found.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert found == []
