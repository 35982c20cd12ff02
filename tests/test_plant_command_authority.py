"""The plant's command authority on its own (sfc_plant.command_authority.CommandAuthority): no
simulator, no loop, no clock; the wall times are passed in. The same decisions through the whole
state machine: tests/test_plant_lockstep.py."""
import subprocess
import sys

import pytest

from sfc_contract.authority import Signer, Verifier
from sfc_contract.units import M3S_PER_ML_MIN as ML
from sfc_plant.actions import Log, PublishAuthority, Setpoint
from sfc_plant.command_authority import CommandAuthority
from sfc_plant.config import PlantNodeConfig
from sfc_plant.plant_core import Flows

KEY = bytes(range(32))
OPERATOR_KEY = bytes(range(100, 132))
NOM = (20 * ML, 20 * ML, 600 * ML)
HELD = Flows(*NOM, source="mpc")


def signed(signer, step=3, source="mpc", t_s=150.0):
    stamp_ns = int(round(t_s * 1e9))
    s = signer.sign(step, stamp_ns, *NOM, source)
    return Setpoint(*NOM, source=source, step=step, stamp_s=t_s, controller_id=s.controller_id,
                    sequence=s.sequence, auth_tag=s.auth_tag, stamp_ns=stamp_ns)


@pytest.fixture
def authority():
    cfg = PlantNodeConfig(authority_controller="sfc_mpc_node", authority_operator="sfc_operator")
    verifier = Verifier({"sfc_mpc_node": KEY, "sfc_operator": OPERATOR_KEY})
    return CommandAuthority(cfg, verifier, now=10.0)


def test_it_decides_who_commands_in_each_mode(authority):
    mpc = Signer(KEY, "sfc_mpc_node", first_sequence=5)
    operator = Signer(OPERATOR_KEY, "sfc_operator", first_sequence=7)
    first = signed(mpc)
    assert authority.screen(first) is None and authority.check(first) is None
    authority.accept(first)
    assert authority.check(first)[0] == "replayed_sequence"          # its number is spent
    assert authority.check(signed(operator, source="manual"))[0] == "not_in_command"     # not its turn
    log = authority.set_mode("manual", "by test", step=3, t_s=150.0)
    assert isinstance(log, Log) and "controller -> manual at plant step 3" in log.text
    assert authority.set_mode("manual", "again", step=4, t_s=200.0) is None    # no change, no line
    assert authority.commanding_id() == "sfc_operator" and authority.mode_changes == 1
    assert authority.check(signed(mpc))[0] == "not_in_command"
    assert authority.check(signed(operator, source="manual")) is None
    with pytest.raises(ValueError, match="command_mode 'auto' is not one of controller, manual"):
        authority.set_mode("auto", "", step=4, t_s=200.0)


def test_refusals_are_counted_and_reported_once_per_period(authority):
    rogue = Signer(bytes(32), "sfc_mpc_node", first_sequence=1)              # the wrong key
    for step in range(3):
        sp = signed(rogue, step=step)
        refusal = authority.refuse(sp, *authority.check(sp))
        assert refusal.category == "bad_tag"
    assert authority.refused == 3 and authority.refusals == {"bad_tag": 3}
    report = authority.report(["/sfc_mpc_node", "/x/intruder"], now=12.5, t_s=150.0, keeping=HELD)
    assert [type(a) for a in report] == [Log, Log, PublishAuthority]
    assert "intruder" in report[0].text and report[1].throttled == "refusals"
    status = report[-1]
    kv = dict(status.diagnostics)
    assert status.level == "error" and status.t_s == 150.0 and authority.alarm
    assert kv["window.bad_tag"] == "3" and kv["window_s"] == "2.500" and kv["unauthorized_publishers"] == "/x/intruder"
    # the next period: nothing refused, the same intruder (not logged again), still the alarm
    report = authority.report(["/sfc_mpc_node", "/x/intruder"], now=13.5, t_s=200.0, keeping=HELD)
    assert [type(a) for a in report] == [PublishAuthority] and report[0].level == "error"
    assert dict(report[0].diagnostics)["refused_in_window"] == "0"
    report = authority.report(["/sfc_mpc_node"], now=14.5, t_s=250.0, keeping=HELD)
    assert report[0].level == "ok" and not authority.alarm and authority.refused == 3


def test_without_a_key_every_contract_source_commands_in_controller_mode():
    authority = CommandAuthority(PlantNodeConfig(), None, now=0.0)
    sp = Setpoint(*NOM, source="fallback", step=0, stamp_s=0.0)
    assert authority.check(sp) is None
    authority.set_mode("manual", "", step=0, t_s=0.0)
    assert authority.check(sp)[0] == "not_in_command"
    assert authority.report([], now=1.0, t_s=0.0, keeping=HELD)[-1].level == "warn"


def test_it_imports_no_ros():
    code = ("import sys, sfc_plant.command_authority, sfc_plant.actions; "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'sfc_ros', 'sfc_interfaces')); "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
