"""sfc_mpc_node as a process (started with sfc_ros.launcher on a private domain, with the shipped
parameter file as `sfc run` starts it): setpoints answer NarxState messages (stamp, step, source),
fallback on invalid states, never out of bounds / NaN, clean SIGINT exit, no torch on the import
path."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from support.artifacts import random_artifact
from support.nodes import ControllerProbe

from sfc_contract import paths
from sfc_contract.narx import INPUT_NAMES, LAG, OUTPUT_NAMES, regressor
from sfc_contract.window import FLOW_WINDOW_M3S, NOMINAL_FLOWS_M3S, NOMINAL_W_CRYST
from sfc_ros.launcher import Graph, ros_env

pytestmark = pytest.mark.ros

#: the nominal inputs in NARX order
U_NOM = np.array([NOMINAL_FLOWS_M3S["q_pm_m3s"], NOMINAL_FLOWS_M3S["q_tm_m3s"], NOMINAL_FLOWS_M3S["q_air_m3s"],
                  NOMINAL_W_CRYST])


def test_node_module_does_not_import_torch(ros_available, ros_domain):
    code = ("import sys; import sfc_mpc_node.mpc_node, sfc_mpc_node.mpc; "
            "print('TORCH' if 'torch' in sys.modules else 'NOTORCH')")
    out = subprocess.run([sys.executable, "-c", code], env=ros_env(ros_domain), capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("NOTORCH"), out.stdout + out.stderr


def _state_msg(NarxState, art, step, valid=True, reason="", nan=False):
    Y = [art.y_mean.copy()] * LAG
    for _ in range(40):
        Y.insert(0, art.predict_numpy(regressor(np.array(Y[:LAG]), U_NOM, np.tile(U_NOM, (LAG - 1, 1))))["mean"])
    m = NarxState()
    m.header.stamp.sec = 50 * step
    m.header.stamp.nanosec = 1234
    m.step = step
    m.lag = LAG
    m.output_names = list(OUTPUT_NAMES)
    m.input_names = list(INPUT_NAMES)
    y = np.array(Y[:LAG])
    if nan:
        y[0, 5] = math.nan
    m.y_history = y.reshape(-1).tolist()
    m.u_history = np.tile(U_NOM, (LAG, 1)).reshape(-1).tolist()
    m.w_cryst = NOMINAL_W_CRYST
    m.valid = valid
    m.reason = reason
    return m


def test_node_answers_states_with_bounded_setpoints_and_fallbacks(ros_available, ros_domain, tmp_path,
                                                                  monkeypatch):

    from sfc_interfaces.msg import NarxState
    from sfc_mpc_node.surrogate import save_artifact

    art = random_artifact("nn", seed=2)
    model = str(tmp_path / "nn.json")
    save_artifact(art, model)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")      # as the launcher's nodes
    graph = Graph(ros_domain, str(tmp_path / "logs"))
    mpc = graph.start("mpc", "sfc_mpc_node", "mpc_node",
                      params={"model_kind": "nn", "model_path": model, "horizon": 6, "use_sim_time": False},
                      params_files=[str(paths.bringup_file("config", "mpc.yaml"))])
    probe = ControllerProbe(ros_domain, "sfc_test_mpc_probe", mpc)
    sps, diags, pub, spin_until = probe.sps, probe.diags, probe.pub, probe.spin_until
    try:
        spin_until(lambda: pub.get_subscription_count() >= 1, 60.0, "mpc node subscribed")
        probe.publish_feed(NOMINAL_W_CRYST)
        cases = [dict(step=3), dict(step=4, valid=False, reason="stale measurement"),
                 dict(step=5, nan=True), dict(step=6)]
        for i, c in enumerate(cases):
            pub.publish(_state_msg(NarxState, art, **c))
            spin_until(lambda: len(sps) >= i + 1 and len(diags) >= i + 1, 60.0, f"setpoint {i + 1}")
        window = [FLOW_WINDOW_M3S[n] for n in ("q_pm_m3s", "q_air_m3s", "q_tm_m3s")]
        for sp, c in zip(sps, cases):
            assert sp.step == c["step"]
            assert sp.header.stamp.sec == 50 * c["step"] and sp.header.stamp.nanosec == 1234
            q = np.array([sp.q_pm_m3s, sp.q_air_m3s, sp.q_tm_m3s])
            assert np.all(np.isfinite(q)), q
            assert all(lo <= v <= hi for v, (lo, hi) in zip(q, window)), q
        assert [s.source for s in sps] == ["mpc", "fallback", "fallback", "mpc"]
        d = diags
        assert d[0].success and not d[0].fallback and d[0].model_kind == "nn"
        assert d[0].n_scenarios == 1 and d[0].horizon == 6 and len(d[0].predicted_d90_m) == 6
        assert d[0].iterations > 0 and math.isfinite(d[0].cost)
        assert d[0].solver_used == "sqp" and d[3].solver_used == "sqp"     # the default solver answered
        assert d[0].backoff_m == pytest.approx(6e-4 - d[0].predicted_d90_m[0])
        assert d[1].fallback and "stale measurement" in d[1].fallback_reason
        assert d[2].fallback and "non-finite" in d[2].fallback_reason
        # the fallback after a good solve is the last plan's next input
        assert d[1].q_pm_m3s != 0.0 and d[3].success
    finally:
        probe.close()
        rc = graph.stop()["mpc"]
    text = mpc.output()
    assert "Traceback" not in text, text
    assert rc == 0, text
    assert "mpc ready" in text
