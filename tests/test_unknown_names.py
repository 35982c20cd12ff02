"""Unknown names refused with the nearest declared one (issue 27, item 2).

rclpy ignores a parameter override that a node never declares, so `-p lockstep_timout_s:=3.0`,
a params file's `seeed: 4`, a misspelt node key or the bridge's `adress` used to run on the
defaults without a word. Every sfc node now refuses them before it builds anything (one line,
exit 2, nothing created), and so do `sfc run` for the scenario's `mpc` mapping and the config
mapping check. Also here: rclpy's own parameter exceptions (a value out of its declared range or
of the wrong type) give one line and exit 2, not a traceback (mpc_node `-p horizon:=500`).
"""
from __future__ import annotations

import os
import subprocess

import pytest

from sfc_contract.names import did_you_mean, nearest, node_key_matches, unknown_names

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SFC = os.path.join(ROOT, "bin", "sfc")


# ------------------------------------------------------------------------------ pure helpers
def test_nearest_names_the_closest_declared_name_or_none():
    known = ["lockstep_timeout_s", "seed", "sample_time_s"]
    assert nearest("lockstep_timout_s", known) == "lockstep_timeout_s"
    assert nearest("seeed", known) == "seed"
    assert nearest("xyzzy", known) is None
    assert did_you_mean("sampel_time_s", known) == " (did you mean 'sample_time_s'?)"
    assert did_you_mean("xyzzy", known) == ""
    assert unknown_names("parameter", ["seeed", "xyzzy"], known) == \
        "unknown parameters 'seeed' (did you mean 'seed'?), 'xyzzy'"


@pytest.mark.parametrize("key, applies", [
    ("/**", True), ("/**/sfc_plant", True), ("sfc_plant", True), ("/sfc_plant", True), ("sfc_*", True),
    ("/ns/sfc_plant", False), ("sfc_plnt", False), ("/**/ns/sfc_plant", False), ("/*/sfc_plant", False)])
def test_node_key_matches_follows_rcl_wildcards(key, applies):
    assert node_key_matches(key, "/sfc_plant") is applies


def test_node_key_matches_a_namespaced_node():
    assert node_key_matches("/ns/sfc_plant", "/ns/sfc_plant")
    assert node_key_matches("/*/sfc_plant", "/ns/sfc_plant")
    assert node_key_matches("/**", "/a/b/sfc_plant")
    assert not node_key_matches("sfc_plant", "/ns/sfc_plant")


def test_check_mapping_suggests_the_parameter():
    from sfc_contract.config import check_mapping
    from sfc_plant.config import PlantNodeConfig

    assert check_mapping(PlantNodeConfig, {"seeed": 1}) == \
        ["seeed: not a parameter of PlantNodeConfig (did you mean 'seed'?)"]


# ------------------------------------------------------------------------------ the scenario's mpc mapping
def _request(tmp_path, mpc, **kw):
    from sfc_contract.scenario import load_scenario
    from sfc_experiments.request import RunRequest

    scenario = load_scenario("case_study_1").with_overrides(mpc=mpc)
    return RunRequest(scenario=scenario, model="nn", out=str(tmp_path / "bag"), **kw), scenario


@pytest.mark.parametrize("mpc, expected", [
    ({"horizn": 3}, "unknown key 'horizn' (did you mean 'horizon'?)"),
    ({"horizon": -3}, "horizon: -3 outside"),
    ({"horizon": "20"}, "horizon: expected int, got str"),
    ({"deadline_s": float("nan")}, "deadline_s: nan is not finite"),
    ({"solver": "ipop"}, "solver: 'ipop' is not one of"),
])
def test_scenario_mpc_mapping_is_checked_before_anything_runs(tmp_path, mpc, expected):
    from sfc_experiments.api import check_request
    from sfc_experiments.errors import ConfigError

    request, scenario = _request(tmp_path, mpc)
    with pytest.raises(ConfigError) as err:
        check_request(request, scenario)
    assert "mpc: " in str(err.value) and expected in str(err.value), str(err.value)


def test_scenario_mpc_mapping_of_the_shipped_scenarios_passes(tmp_path):
    from sfc_contract.paths import bringup_file
    from sfc_contract.scenario import load_scenario
    from sfc_experiments.api import check_controller_parameters
    from sfc_experiments.request import RunRequest

    for path in sorted(bringup_file("scenarios").glob("*.yaml")):
        scenario = load_scenario(path)
        check_controller_parameters(RunRequest(scenario=scenario, model="cqr"), scenario)


def test_sfc_run_with_a_misspelt_mpc_key_is_one_line_exit_2_nothing_left(tmp_path):
    scen = tmp_path / "typo.yaml"
    scen.write_text("name: typo\ncontrol_steps: 2\nmpc: {horizn: 3}\n")
    out = tmp_path / "bag"
    p = subprocess.run([SFC, "run", "--model", "nn", "--scenario", str(scen), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert "horizn" in lines[0] and "did you mean 'horizon'" in lines[0]
    assert not any(tmp_path.glob("bag*"))


# ------------------------------------------------------------------------------ the real nodes
#: role -> (package, executable, a declared parameter, its misspelling, a valid value)
NODES = {
    "plant": ("sfc_plant", "plant_node", "lockstep_timeout_s", "lockstep_timout_s", "3.0"),
    "estimator": ("sfc_estimator", "estimator_node", "sample_time_s", "sampel_time_s", "50.0"),
    "mpc": ("sfc_mpc_node", "mpc_node", "horizon", "horizn", "3"),
    "open_loop": ("sfc_mpc_node", "open_loop_node", "horizon", "horizn", "3"),
    "recorder": ("sfc_bags", "recorder_node", "compression", "compresion", "none"),
    "bridge": ("sfc_foxglove", "bridge_node", "address", "adress", "0.0.0.0"),
    "replay": ("sfc_bags", "replay_node", "rate", "rat", "2.0"),
}


def refusal(ros_domain, tmp_path, role, params=(), params_files=(), args=(), package=None, exe=None) -> str:
    """``role``'s node started with these exits 2 with one line and no traceback; that line."""
    from sfc_ros.launcher import Graph

    package = package or NODES[role][0]
    exe = exe or NODES[role][1]
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        ros_args = ["--ros-args", *args] if args else []
        node = graph.start(role, package, exe, params=dict(params), params_files=list(params_files), args=ros_args)
        rc = node.wait(timeout=90)
        text = node.output()
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in text, (rc, text)
    return lines[0]


@pytest.mark.ros
@pytest.mark.parametrize("role", sorted(NODES))
def test_a_misspelt_parameter_is_refused_by_every_node(ros_available, ros_domain, tmp_path, role):
    _, _, name, typo, value = NODES[role]
    out = tmp_path / "bag"
    line = refusal(ros_domain, tmp_path, role, args=["-p", f"{typo}:={value}"],
                   params={"output_dir": str(out)} if role == "recorder" else {})
    assert f"unknown parameter '{typo}' (did you mean '{name}'?)" in line, line
    assert not out.exists()                       # the recorder created no bag


@pytest.mark.ros
@pytest.mark.parametrize("text, said", [
    ("/**:\n  ros__parameters:\n    seeed: 4\n", "unknown parameter 'seeed' (did you mean 'seed'?)"),
    ("sfc_plnt:\n  ros__parameters:\n    seed: 4\n",
     "node key 'sfc_plnt' applies to no node (did you mean 'sfc_plant'?)"),
], ids=["misspelt key", "misspelt node key"])
def test_a_misspelt_name_in_a_params_file_is_refused(ros_available, ros_domain, tmp_path, text, said):
    f = tmp_path / "plant.yaml"
    f.write_text(text)
    line = refusal(ros_domain, tmp_path, "plant", params_files=[str(f)])
    assert said in line, line


@pytest.mark.ros
def test_a_params_file_for_several_graph_nodes_is_accepted(ros_available, ros_domain, tmp_path):
    """A file may hold the sections of several nodes of the graph: the plant takes its own and
    leaves the estimator's (then stops on the value it was given for its own, a bad one)."""
    f = tmp_path / "graph.yaml"
    f.write_text("sfc_estimator:\n  ros__parameters:\n    sample_time_s: 50.0\n"
                 "sfc_plant:\n  ros__parameters:\n    sample_time_s: 1.0\n")
    line = refusal(ros_domain, tmp_path, "plant", params_files=[str(f)])
    assert "sample_time_s" in line and "unknown" not in line and "node key" not in line, line


@pytest.mark.ros
@pytest.mark.parametrize("args, expected", [
    (["-p", "horizon:=500"], "horizon"),
    (["-p", "horizon:=2.5"], "horizon"),
    (["-p", "deadline_s:=.nan"], "deadline_s"),
])
def test_mpc_node_parameter_errors_are_one_line(ros_available, ros_domain, tmp_path, args, expected):
    line = refusal(ros_domain, tmp_path, "mpc", args=args)
    assert line.startswith("sfc_mpc_node: configuration error: ") and expected in line, line


@pytest.mark.ros
def test_mpc_node_a_string_horizon_in_a_file_is_one_line(ros_available, ros_domain, tmp_path):
    f = tmp_path / "mpc.yaml"
    f.write_text("sfc_mpc_node:\n  ros__parameters:\n    horizon: \"20\"\n")
    line = refusal(ros_domain, tmp_path, "mpc", params_files=[str(f)])
    assert line.startswith("sfc_mpc_node: configuration error: ") and "horizon" in line, line
