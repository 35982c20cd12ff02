"""sfc_mpc_node's open_loop_node: its parameter file against its dataclasses, and the node as a
process (sfc_ros.launcher on a private domain, with the shipped parameter file as `sfc run
--open-loop` starts it): one planning solve at the first valid NarxState, then the plan's input
for every step whatever the state says, answering each state's step and stamp, signed for the
plant's command authority; diagnostics per answer marked open loop."""
from __future__ import annotations

import math

import numpy as np
import pytest
from support.artifacts import random_artifact
from support.nodes import ControllerProbe
from test_mpc_node import U_NOM, _state_msg

from sfc_contract import paths
from sfc_contract.authority import Verifier, fresh_key_file, load_key, stamp_ns
from sfc_contract.config import check_mapping, from_parameters, param_specs
from sfc_contract.narx import NarxState
from sfc_contract.yamlio import load_yaml
from sfc_mpc_node.mpc import MpcConfig, MultiStageMpc
from sfc_mpc_node.mpc.open_loop import STATUS_OPEN_LOOP, OpenLoopController
from sfc_mpc_node.open_loop_config import OpenLoopNodeConfig
from sfc_ros.launcher import Graph

YAML = paths.bringup_file("config", "open_loop.yaml")
CLASSES = (OpenLoopNodeConfig, MpcConfig)


def _file_parameters() -> dict:
    doc = load_yaml(YAML, what="parameter file")
    assert list(doc) == ["sfc_open_loop"]
    return dict(doc["sfc_open_loop"]["ros__parameters"])


def test_parameter_file_lists_every_parameter_at_its_default():
    params = _file_parameters()
    assert params.pop("use_sim_time") is True
    names = [{s.name for s in param_specs(cls)} for cls in CLASSES]
    assert not names[0] & names[1]
    assert set(params) == names[0] | names[1], sorted(set(params) ^ (names[0] | names[1]))
    for cls in CLASSES:
        mine = {k: v for k, v in params.items() if k in {s.name for s in param_specs(cls)}}
        assert check_mapping(cls, mine, where=f"{YAML.name}: ") == []
        for spec in param_specs(cls):
            assert type(mine[spec.name]) is type(spec.default) and mine[spec.name] == spec.default, spec.name
        assert from_parameters(cls, mine) == cls()
    # the MPC block is mpc.yaml's
    mpc = load_yaml(paths.bringup_file("config", "mpc.yaml"), what="parameter file")["sfc_mpc_node"]["ros__parameters"]
    assert {k: params[k] for k in names[1]} == {k: mpc[k] for k in names[1]}


def test_node_config_checks_its_values():
    assert OpenLoopNodeConfig().artifact_path() == str(paths.model_path("nn"))
    with pytest.raises(ValueError, match="plan_steps"):
        OpenLoopNodeConfig(plan_steps=0)
    with pytest.raises(ValueError, match="model_kind"):
        OpenLoopNodeConfig(model_kind="svm")


@pytest.mark.ros
def test_open_loop_node_plans_once_and_answers_every_step_from_the_plan(ros_available, ros_domain, tmp_path,
                                                                       monkeypatch):

    from sfc_interfaces.msg import NarxState as NarxStateMsg
    from sfc_mpc_node.surrogate import save_artifact

    art = random_artifact("nn", seed=2)
    model = str(tmp_path / "nn.json")
    save_artifact(art, model)
    plan_steps = 5
    scenario_mpc = {"objective": "tracking", "d50_target_m": 3.4e-4, "d90_max_m": 1e-2}
    key_file = fresh_key_file(str(tmp_path / "authority.key"))          # as sfc run makes one per run
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    graph = Graph(ros_domain, str(tmp_path / "logs"))
    node_proc = graph.start("open_loop", "sfc_mpc_node", "open_loop_node",
                            params={"model_kind": "nn", "model_path": model, "plan_steps": plan_steps,
                                    "use_sim_time": False, "authority_key_file": key_file, **scenario_mpc},
                            params_files=[str(YAML)])
    probe = ControllerProbe(ros_domain, "sfc_test_open_loop_probe", node_proc)
    sps, diags, pub, spin_until = probe.sps, probe.diags, probe.pub, probe.spin_until

    # warm-up (invalid), the planning state, then states that differ (w_cryst, values, validity)
    cases = [dict(step=3, valid=False, reason="history not full"), dict(step=4), dict(step=5, nan=True),
             dict(step=6, valid=False, reason="stale measurement"), dict(step=7), dict(step=8),
             dict(step=9)]
    msgs = []
    for c in cases:
        m = _state_msg(NarxStateMsg, art, **c)
        if c["step"] >= 5:
            m.w_cryst = 0.004 if c["step"] % 2 else 0.001           # the disturbance moves
            m.y_history = (np.array(m.y_history) * (1 + 0.01 * (c["step"] - 5))).tolist()
        msgs.append(m)
    try:
        spin_until(lambda: pub.get_subscription_count() >= 1, 60.0, "open-loop node subscribed")
        probe.publish_feed(float(U_NOM[3]))
        for i, m in enumerate(msgs):
            pub.publish(m)
            spin_until(lambda: len(sps) >= i + 1 and len(diags) >= i + 1, 60.0, f"setpoint {i + 1}")
    finally:
        probe.close()
        rc = graph.stop()["open_loop"]
    text = node_proc.output()
    assert "Traceback" not in text, text
    assert rc == 0, text
    assert "open loop ready" in text and f"open-loop plan: {plan_steps} steps from step 4" in text

    # the same plan from the ROS-free core with the same configuration
    cfg = MpcConfig(**scenario_mpc).replace(horizon=plan_steps, deadline_s=OpenLoopNodeConfig().plan_deadline_s)
    core = OpenLoopController(MultiStageMpc.from_artifact(art, cfg))
    m4 = msgs[1]
    core.step(NarxState.from_flat(m4.y_history, m4.u_history, m4.w_cryst, list(m4.output_names),
                                  list(m4.input_names), lag=m4.lag, step=4))
    plan = core.plan

    verifier = Verifier({"sfc_open_loop": load_key(key_file)})
    for sp, c in zip(sps, cases):
        assert sp.step == c["step"] and sp.header.stamp.sec == 50 * c["step"] and sp.header.stamp.nanosec == 1234
        # signed as mpc_node signs (sfc_ros.authority), under the node's name, the fallbacks too
        assert sp.controller_id == "sfc_open_loop"
        assert verifier.check(sp.step, stamp_ns(sp.header.stamp.sec, sp.header.stamp.nanosec), sp.q_pm_m3s,
                              sp.q_air_m3s, sp.q_tm_m3s, sp.source, sp.sequence, sp.controller_id,
                              bytes(sp.auth_tag)) is None, sp
        verifier.accept(sp.controller_id, sp.sequence)
    assert [s.source for s in sps] == ["fallback"] + ["mpc"] * 5 + ["fallback"]
    for i, (sp, d) in enumerate(zip(sps[1:6], diags[1:6])):
        q = np.array([sp.q_pm_m3s, sp.q_tm_m3s, sp.q_air_m3s])
        assert np.allclose(q, plan[i], rtol=1e-9, atol=0), (i, q, plan[i])
        assert d.success and not d.fallback and d.model_kind == "nn"
        assert d.horizon == plan_steps - i and len(d.predicted_d90_m) == plan_steps - i
        if i == 0:
            assert d.status.startswith("Solve") and d.iterations > 0
        else:
            assert d.status == STATUS_OPEN_LOOP and d.solve_time_s == 0.0 and d.iterations == 0
        assert math.isfinite(d.cost)
    assert diags[0].fallback and "history not full" in diags[0].fallback_reason
    assert diags[6].fallback and "exhausted" in diags[6].fallback_reason
    last = sps[6]
    assert np.allclose([last.q_pm_m3s, last.q_tm_m3s, last.q_air_m3s], plan[-1], rtol=1e-9, atol=0)
