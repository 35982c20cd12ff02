"""The sfc interfaces: every message round-trips through CDR and crosses processes over Fast DDS."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import pytest
from support.sample_msgs import MESSAGE_TYPES, sample, to_dict

from sfc_ros.launcher import allocate_domain, release_domain, ros_env

HERE = os.path.dirname(os.path.abspath(__file__))
PUBSUB = os.path.join(HERE, "support", "pubsub.py")


@pytest.mark.parametrize("type_name", MESSAGE_TYPES)
def test_message_round_trips_through_rclpy_serialization(ros_available, type_name):
    from rclpy.serialization import deserialize_message, serialize_message

    import sfc_interfaces.msg as m

    msg_type = getattr(m, type_name)
    original = sample(type_name, 3)
    data = serialize_message(original)
    assert isinstance(data, bytes) and len(data) > 8
    back = deserialize_message(data, msg_type)
    assert to_dict(back) == to_dict(original)
    assert back == original
    # every field was set to something other than its default, so the round trip proves each field
    default = to_dict(msg_type())
    for field, value in to_dict(original).items():
        assert value != default[field], f"{type_name}.{field} sample equals its default"


def test_flow_setpoint_source_constants(ros_available):
    import sfc_interfaces.msg as m

    assert (m.FlowSetpoint.SOURCE_MPC, m.FlowSetpoint.SOURCE_FALLBACK, m.FlowSetpoint.SOURCE_MANUAL) == (
        "mpc", "fallback", "manual")


def test_messages_carry_units_in_their_field_names(ros_available):
    import sfc_interfaces.msg as m

    unitless_ok = {"header", "step", "lag", "source", "valid", "reason", "particle_count", "w_cryst",
                   "output_names", "input_names", "y_history", "u_history", "counts", "model_kind",
                   "success", "fallback", "status", "solver_used", "fallback_reason", "iterations", "cost",
                   "stage_cost", "n_scenarios", "horizon", "held", "controller_id", "sequence", "auth_tag",
                   "signer_id", "signer_sequence", "signer_tag", "mode"}
    suffixes = ("_k", "_m", "_m3s", "_kgkg", "_s")
    for type_name in MESSAGE_TYPES:
        for field in getattr(m, type_name).get_fields_and_field_types():
            assert field in unitless_ok or field.endswith(suffixes), f"{type_name}.{field} has no unit suffix"


def _start(args, domain):
    return subprocess.Popen([sys.executable, PUBSUB, *args], env=ros_env(domain), cwd=HERE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _ready(proc) -> bool:
    """Read the process's output up to its READY line. Fast DDS may print a log line first (e.g. a
    shared-memory port it could not lock, after which it uses UDP): skip those."""
    for line in proc.stdout:
        if line.strip() == "READY":
            return True
    return False


def test_every_message_crosses_processes_and_other_domain_receives_nothing(ros_available, ros_domain):
    """One publisher process per type on the test's domain; subscribers there get all, a subscriber
    on another (allocated) domain none."""
    n = 5
    domain, other = ros_domain, allocate_domain()
    subs, outsider, pubs = {}, None, []
    try:
        subs = {t: _start(["sub", t, str(n), "25"], domain) for t in MESSAGE_TYPES}
        outsider = _start(["sub", "OutletMeasurement", "1", "8"], other)
        for proc in [*subs.values(), outsider]:
            assert _ready(proc), proc.stderr.read() if proc.poll() is not None else "no READY line"
        pubs = [_start(["pub", t, str(n)], domain) for t in MESSAGE_TYPES]
        for pub in pubs:
            pub.wait(timeout=60)
            assert pub.returncode == 0, pub.stderr.read()
        for type_name, proc in subs.items():
            out, err = proc.communicate(timeout=60)
            assert proc.returncode == 0, err
            got = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
            expected = [json.loads(json.dumps(to_dict(sample(type_name, i)))) for i in range(n)]
            assert got == expected, f"{type_name}: received {len(got)} of {n} or altered"
        out, err = outsider.communicate(timeout=30)
        assert outsider.returncode == 0, err
        assert [line for line in out.splitlines() if line.startswith("{")] == [], "domain isolation broken"
    finally:
        for proc in [*subs.values(), outsider, *pubs]:
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
        release_domain(other)


def test_sample_values_are_finite(ros_available):
    for type_name in MESSAGE_TYPES:
        for value in to_dict(sample(type_name)).values():
            if isinstance(value, float):
                assert math.isfinite(value)
