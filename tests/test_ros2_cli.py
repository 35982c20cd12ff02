"""The graph under the real ROS 2 Jazzy command line and launch system, as a user on a ROS 2 install
drives it: ``ros2 launch sfc_bringup sfc_closed_loop.launch.py`` (to its end, and Ctrl-C of it),
``ros2 run`` of every installed executable, ``ros2 topic echo / hz``, ``ros2 node list / info``,
``ros2 param list / get / set`` and ``ros2 interface show``.

Needs ``ros2`` and launch_ros: .ros2cli/ (``make test`` builds it where its sources are available)
or a ROS 2 install on PATH; the ``ros2_cli`` fixture skips with the reason elsewhere. Every test has
its own ROS_DOMAIN_ID with discovery on this host; every ``ros2`` verb that can runs with
``--no-daemon`` (no ros2 daemon is left behind; the module stops one if a verb started it).
Waits are budgets for a loaded machine, never assertions on time.
"""
from __future__ import annotations

import concurrent.futures as cf
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import INSTALL, ROOT
from support.nodes import scenario_file
from support.series import closed_loop_series

from sfc_contract import topics
from sfc_ros.launcher import allocate_domain, release_domain, ros_env

LAUNCH = ["ros2", "launch", "sfc_bringup", "sfc_closed_loop.launch.py"]
#: the node names of the closed loop, by the executable launch_ros names its process after
GRAPH = {"recorder_node": "/sfc_recorder", "estimator_node": "/sfc_estimator",
         "mpc_node": "/sfc_mpc_node", "plant_node": "/sfc_plant"}
STEPS = 10              # control steps of the default-suite launch (the slow test runs all 150)
SWITCH_AFTER = 5        # ... with the feed's w_cryst step after 5 of them
#: every verb that looks at the graph: its own node (no ros2 daemon), discovering for 2 s first (a
#: verb that did not discover its node in that time is retried: ``Live.ros2``)
NO_DAEMON = ("--no-daemon", "--spin-time", "2")
#: what a verb says when its node was not discovered within the spin time
UNDISCOVERED = ("Node not found", "Unable to find node", "does not appear to be published yet")
OUTLET_TYPE = "sfc_interfaces/msg/OutletMeasurement"


def _env(cli: dict, domain: int) -> dict:
    env = ros_env(domain)
    env.update(cli)
    return env


def ros2(cli: dict, domain: int, *args, timeout: float = 180.0) -> subprocess.CompletedProcess:
    return subprocess.run(["ros2", *map(str, args)], env=_env(cli, domain), capture_output=True,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def _stop_daemon(cli: dict, domain: int) -> None:
    """Stop the ros2 daemon of ``domain`` if a verb started one (the daemon's own stop verb)."""
    ros2(cli, domain, "daemon", "stop", timeout=60)


class Launch:
    """``ros2 launch sfc_bringup sfc_closed_loop.launch.py name:=value ...`` in its own process
    group (as from a terminal), output to ``log``; its log directory (ROS_LOG_DIR) beside it."""

    def __init__(self, cli: dict, domain: int, log: Path, **arguments):
        self.log = Path(log)
        self.ros_log = self.log.with_name(f"{self.log.stem}_ros_log")
        cmd = [*LAUNCH, *[f"{k}:={v}" for k, v in arguments.items()]]
        with open(self.log, "w") as fh:
            self.popen = subprocess.Popen(cmd, env={**_env(cli, domain), "ROS_LOG_DIR": str(self.ros_log)},
                                          stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                          start_new_session=True)

    def assert_run_files(self, roles=("recorder", "estimator", "mpc", "plant")) -> None:
        """After the launch: its log directory keeps each node's values file, and the run's keys
        (sfc/keys/) are gone."""
        run = _run_dir(self.ros_log)
        assert sorted(f.name for f in run.iterdir()) == sorted(f"{r}.yaml" for r in roles), list(run.iterdir())
        assert not [f for f in self.ros_log.rglob("*") if f.suffix in (".key", ".keyring")]

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def alive(self) -> bool:
        return self.popen.poll() is None

    def wait_for(self, *words: str, budget_s: float) -> bool:
        """Until the output holds every one of ``words`` (True) or the launch ended / the budget
        is spent (False)."""
        end = time.monotonic() + budget_s
        while time.monotonic() < end and self.alive():
            text = self.output()
            if all(w in text for w in words):
                return True
            time.sleep(0.5)
        return all(w in self.output() for w in words)

    def wait(self, budget_s: float) -> int:
        try:
            return self.popen.wait(timeout=budget_s)
        except subprocess.TimeoutExpired:
            self.kill()
            pytest.fail(f"ros2 launch still running after {budget_s} s:\n{self.output()[-4000:]}")

    def interrupt(self, times: int = 1) -> None:
        """Ctrl-C in the terminal: SIGINT to the whole process group (launch and every node)."""
        for i in range(times):
            if i:
                time.sleep(0.3)
            try:
                os.killpg(self.popen.pid, signal.SIGINT)
            except ProcessLookupError:
                pass

    def kill(self) -> None:
        try:
            os.killpg(self.popen.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.popen.wait()

    def node_exit_codes(self) -> dict:
        """Exit code of each node process, as launch reports it ({executable: code}). A process whose
        code launch never learnt -- Python's asyncio child watcher lost the race to reap it and
        launch says "Unknown child process pid N, will report returncode 255" -- is UNKNOWN_EXIT, not
        255: that is launch's own limitation, not the node's exit (seen once in a CI run, at Ctrl-C)."""
        text = self.output()
        lost = {int(m.group(1)) for m in re.finditer(r"Unknown child process pid (\d+), will report returncode 255",
                                                    text)}
        codes = {m.group(1): 0 for m in re.finditer(
            r"\[INFO\] \[([a-z_]+)-\d+\]: process has finished cleanly", text)}
        for m in re.finditer(r"\[ERROR\] \[([a-z_]+)-\d+\]: process has died \[pid (\d+), exit code (-?\d+)", text):
            code = int(m.group(3))
            codes[m.group(1)] = UNKNOWN_EXIT if code == 255 and int(m.group(2)) in lost else code
        return codes


#: a node's exit code that launch could not learn (node_exit_codes)
UNKNOWN_EXIT = "unknown (launch lost the child)"


def _assert_clean_end(launch: Launch, rc: int, nodes=GRAPH, interrupted: bool = False) -> None:
    out = launch.output()
    if interrupted and rc == -signal.SIGINT:
        # the second Ctrl-C came after launch had shut every process down and left its run loop
        # (its SIGINT handler is gone then, and Python dies of the signal): launch's own end, not
        # the graph's -- so only after every node had finished cleanly
        assert "user interrupted with ctrl-c" in out and "process has died" not in out, out[-4000:]
    else:
        assert rc == 0, f"ros2 launch exit code {rc}:\n{out[-4000:]}"
    assert "Traceback" not in out, out[-6000:]
    codes = launch.node_exit_codes()      # the nodes, and the launch file's subscriber wait
    clean = {0, UNKNOWN_EXIT} if interrupted else {0}     # launch's lost exit code: only in its Ctrl-C race
    assert all(codes.get(exe) in clean for exe in nodes), (codes, out[-4000:])
    assert set(codes.values()) <= clean and 0 in codes.values(), (codes, out[-4000:])


# --- ros2 launch: the closed loop to its end, bit for bit as sfc run ---------------------------

@pytest.mark.parametrize("steps", [pytest.param(STEPS, id="10_steps"),
                                   pytest.param(None, id="case_study_1", marks=pytest.mark.slow)])
def test_ros2_launch_runs_the_closed_loop_bit_for_bit_as_sfc_run(ros2_cli, ros_domain, tmp_path, steps):
    """ros2 launch with a scenario, seed and step count ends when the plant has run its last step
    (every node exit 0, no traceback) and its bag holds the same applied setpoints and outlet
    series, bit for bit, as ``sfc run`` with the same scenario, seed and steps; so do the KPIs
    (solve times aside: wall-clock)."""
    from sfc_experiments.kpi import kpis_from_bag

    if steps is None:           # the paper's case study 1 as shipped: 150 steps, its seed
        scenario, launch_args, run_args = "case_study_1", {}, []
    else:
        scenario = scenario_file(tmp_path, SWITCH_AFTER)
        launch_args, run_args = {"seed": 3, "max_steps": steps}, ["--seed", "3", "--steps", str(steps)]
    launch = Launch(ros2_cli, ros_domain, tmp_path / "launch.log", scenario=scenario, model_kind="cqr",
                    output_dir=tmp_path / "launch_bag", **launch_args)
    _assert_clean_end(launch, launch.wait(budget_s=1800), GRAPH)
    launch.assert_run_files()

    p = subprocess.run([f"{ROOT}/bin/sfc", "run", "--scenario", scenario, "--model", "cqr", *run_args,
                        "--out", tmp_path / "run_bag", "--domain-id", str(ros_domain), "--quiet"],
                       env=ros_env(ros_domain), capture_output=True, text=True, timeout=1800,
                       stdin=subprocess.DEVNULL)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]

    got, want = closed_loop_series(tmp_path / "launch_bag"), closed_loop_series(tmp_path / "run_bag")
    from sfc_contract.scenario import load_scenario

    sc = load_scenario(scenario).with_overrides(control_steps=steps)
    assert len(want["outlet_step"]) == sc.max_steps + 1, want["outlet_step"]
    assert sorted(set(want["applied_source"])) == ["fallback", "mpc"], want["applied_source"]
    for key in want:
        a, b = got[key], want[key]
        if isinstance(b, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), key
        else:
            assert a == b, key
    mine, theirs = kpis_from_bag(str(tmp_path / "launch_bag")), kpis_from_bag(str(tmp_path / "run_bag"))
    assert set(mine) == set(theirs)
    same = set(mine) - {"solve_time_mean_s", "solve_time_max_s", "figures"}   # wall-clock, paths
    assert {k: mine[k] for k in same} == {k: theirs[k] for k in same}


# --- launch_ros respawn: the MPC or the estimator killed under ros2 launch comes back ----------------
@pytest.mark.parametrize("exe,ready", [
    ("mpc_node", "mpc ready"),
    pytest.param("estimator_node", "estimator ready", marks=pytest.mark.slow),   # the same path, 70 s
])
def test_ros2_launch_respawns_a_killed_node_and_the_run_ends_cleanly(ros2_cli, ros_domain, tmp_path, exe, ready):
    """SIGKILL of the MPC (or the estimator) once it is ready: launch_ros respawns it after the
    restart policy's delay (sfc_contract.graph.RESTART_POLICIES, in the short-lease DDS profile, so
    the plant never sees two controllers), the new one rejoins, the plant runs to its last step,
    and the launch ends with exit 0 and every other node's clean exit; the bag has every step."""
    from sfc_experiments.completeness import check_bag

    launch = Launch(ros2_cli, ros_domain, tmp_path / "launch.log", scenario=scenario_file(tmp_path, SWITCH_AFTER),
                    model_kind="nn", output_dir=tmp_path / "bag", seed=3, max_steps=STEPS)
    try:
        assert launch.wait_for(ready, budget_s=300), launch.output()[-4000:]
        pid = int(re.search(rf"\[{exe}-\d+\]: process started with pid \[(\d+)\]", launch.output()).group(1))
        os.kill(pid, signal.SIGKILL)
        rc = launch.wait(budget_s=600)
    finally:
        if launch.alive():
            launch.kill()
    out = launch.output()
    assert rc == 0, out[-4000:]
    assert re.search(rf"\[{exe}-\d+\]: process has died \[pid {pid}, exit code -9", out), out[-4000:]
    starts = re.findall(rf"\[{exe}-\d+\]: process started with pid \[(\d+)\]", out)
    assert len(starts) == 2 and int(starts[0]) == pid, starts
    assert out.count(ready) == 2
    codes = launch.node_exit_codes()
    assert all(codes.get(other) == 0 for other in GRAPH if other != exe), codes
    assert "ALARM" not in out and "Traceback" not in out, out[-4000:]
    from sfc_contract.scenario import load_scenario

    steps = load_scenario(scenario_file(tmp_path, SWITCH_AFTER)).with_overrides(control_steps=STEPS).max_steps
    assert check_bag(tmp_path / "bag", steps).complete


# --- ros2 launch controller:=pid: a user's controller in the MPC's place ------------------------
#: the closed loop with the example PID controller (sfc_pid_controller) instead of the MPC
PID_GRAPH = {**{e: n for e, n in GRAPH.items() if e != "mpc_node"}, "pid_controller": "/sfc_pid"}


def test_ros2_launch_with_controller_pid_runs_it_in_the_mpcs_place(ros2_cli, ros_domain, tmp_path):
    """``controller:=pid`` (with a controller_params file keyed by its node name): the PID node
    runs under its node name sfc_pid instead of the MPC, with the MPC's keys (the authority key,
    the mpc key ring) and the plant's authority_controller sfc_pid; the launch ends with exit 0
    when the plant has run its last step, and every applied setpoint in the bag is the PID's
    (controller_id sfc_pid), none held."""
    from sfc_bags.reader import open_bag
    from sfc_contract.scenario import load_scenario
    from sfc_contract.yamlio import load_parameter_file
    from sfc_experiments.completeness import check_bag

    params = tmp_path / "pid.yaml"
    params.write_text("sfc_pid:\n  ros__parameters:\n    d90_margin_m: 4.0e-5\n")     # its default
    scenario = scenario_file(tmp_path, SWITCH_AFTER)
    launch = Launch(ros2_cli, ros_domain, tmp_path / "launch.log", scenario=scenario, controller="pid",
                    controller_params=params, output_dir=tmp_path / "bag", seed=3, max_steps=STEPS)
    _assert_clean_end(launch, launch.wait(budget_s=900), PID_GRAPH)
    out = launch.output()
    assert "[mpc_node-" not in out and "[pid_controller-" in out, out[-4000:]
    roles = ("recorder", "estimator", "controller", "plant")
    launch.assert_run_files(roles)
    run = _run_dir(launch.ros_log)
    values = {r: load_parameter_file(run / f"{r}.yaml")["/**"]["ros__parameters"] for r in roles}
    assert values["plant"]["authority_controller"] == "sfc_pid"
    assert values["controller"]["authority_key_file"] == values["plant"]["authority_key_file"]
    assert values["controller"]["authority_keyring_file"] == str(run / "keys" / "mpc.keyring")

    steps = load_scenario(scenario).with_overrides(control_steps=STEPS).max_steps
    assert f"max_steps={steps} reached" in out, out[-4000:]          # the plant's last step
    assert check_bag(tmp_path / "bag", steps).complete
    applied = [m for _, m in open_bag(str(tmp_path / "bag")).decoded([topics.APPLIED_SETPOINT])]
    assert len(applied) == steps, len(applied)
    bad = [(a.step, a.source, a.controller_id, a.held) for a in applied if a.controller_id != "sfc_pid" or a.held]
    assert not bad, bad


# --- launch_ros' parameter files: what the nodes' pre-check reads (tests/test_params_files.py) ---

CAPTURE = """#!/bin/sh
# a launch prefix: keeps a copy of the node's --params-file files, runs nothing. The plant's exit
# ends the launch (its shutdown stops the others): the plant's copy waits (up to 60 s) until the
# nodes named in CAPTURE_WAIT_FOR have made theirs, each of which leaves a mark in CAPTURE_DIR.done
exe=probe; case "$1" in --*) ;; *) exe="$(basename "$1")"; shift;; esac; n=0; prev=""
for a in "$@"; do
  if [ "$prev" = "--params-file" ]; then n=$((n+1)); cp "$a" "$CAPTURE_DIR/$exe.$n.yaml"; fi
  prev="$a"
done
mkdir -p "$CAPTURE_DIR.done" && touch "$CAPTURE_DIR.done/$exe"
if [ "$exe" = plant_node ]; then
  for w in $CAPTURE_WAIT_FOR; do
    i=0; while [ ! -e "$CAPTURE_DIR.done/$w" ] && [ $i -lt 600 ]; do sleep 0.1; i=$((i+1)); done
  done
fi
"""
ALL_TYPES_LAUNCH = """
from launch import LaunchDescription
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    return LaunchDescription([Node(
        executable="{capture}", name="sfc_probe",
        parameters=[{{"a_float": 1.5, "an_int": 3, "a_bool": True, "a_str": "text", "a_num_str": "1.0",
                     "a_unicode": "\\u00e9\\u00c5", "a_bytes": b"\\x00\\x01\\x02",
                     "floats": [1.0, 2.5], "ints": [1, 2], "mixed": [1, 2.5], "bools": [True, False],
                     "strs": ["a", "b"], "nested": {{"x": 1, "y": [0.5]}},
                     "typed": ParameterValue("5", value_type=str), "yes_str": "yes",
                     "empty_str": "", "subst_list": "[1, 2]"}}])])
"""


def _yaml_entries(text: str) -> dict:
    """{parameter: its lines} of a launch_ros parameter file (``/**: ros__parameters:`` then one
    entry per parameter, a list's items on the lines after it)."""
    entries, key = {}, None
    for ln in text.splitlines()[2:]:
        if ln.startswith("    ") and not ln.startswith("    -"):
            key = ln.split(":", 1)[0].strip()
            entries[key] = [ln]
        elif key is not None:
            entries[key].append(ln)
    return entries


def _tags(entries: dict) -> set:
    return {w for lines in entries.values() for ln in lines for w in ln.split() if w.startswith("!")}


PLANT_DICT_LAUNCH = """
from launch import LaunchDescription
from launch_ros.actions import Node
from sfc_contract.graph import closed_loop_graph
from sfc_contract.scenario import load_scenario


def generate_launch_description():
    plant = closed_loop_graph(load_scenario("case_study_1"), "cqr", authority_key_file="{key}").node("plant")
    return LaunchDescription([Node(package=plant.package, executable=plant.executable, name=plant.name,
                                   parameters=[*plant.params_files, dict(plant.parameters)])])
"""


def _capture_env(ros2_cli: dict, tmp_path: Path) -> tuple:
    """The ``ros2`` environment with --launch-prefix capture.sh's directory and the run's log
    directory (ROS_LOG_DIR) in ``tmp_path``: (env, capture script, captured files, log root)."""
    capture = tmp_path / "capture.sh"
    capture.write_text(CAPTURE)
    capture.chmod(0o755)
    out, logs = tmp_path / "files", tmp_path / "ros_log"
    out.mkdir()
    return {**ros2_cli, "CAPTURE_DIR": str(out), "ROS_LOG_DIR": str(logs)}, capture, out, logs


def _run_dir(logs: Path) -> Path:
    """The launch's own log directory of the one ``ros2 launch`` under ``logs``, its sfc/ files."""
    (run,) = [d for d in logs.iterdir() if d.is_dir() and not d.is_symlink()]
    return run / "sfc"


@pytest.mark.parametrize("arguments", [pytest.param({}, id="defaults"),
                                       pytest.param({"record": "false", "live": "True", "seed": "4",
                                                     "max_steps": "7"}, id="no_record_live")])
def test_launch_file_gives_each_node_its_file_then_its_values_from_the_run_log(ros2_cli, ros_domain, tmp_path,
                                                                                arguments):
    """Through the launch file (``--launch-prefix`` keeps the files it hands each node, runs no
    node): each node gets its sfc_bringup/config file, then the values file the launch wrote into
    its run's log directory (<ROS_LOG_DIR>/<run>/sfc/<role>.yaml, kept) holding exactly
    closed_loop_graph's values for these arguments; the recorder runs only under record, the
    bridge only under live (launch's own reading of the booleans), and the plant's gate counts
    what runs. The run's keys (sfc/keys/: the authority key, one key ring per producer) are gone
    once every node has exited. Both files pass the nodes' pre-check."""
    from sfc_contract.graph import closed_loop_graph
    from sfc_contract.scenario import load_scenario
    from sfc_contract.yamlio import load_parameter_file
    from sfc_ros.run import params_file_problem

    env, capture, out, logs = _capture_env(ros2_cli, tmp_path)
    record, live = (arguments.get(k, d).lower() in ("true", "1") for k, d in (("record", "true"), ("live", "false")))
    exes = {"plant": "plant_node", "estimator": "estimator_node", "mpc": "mpc_node",
            **({"recorder": "recorder_node"} if record else {}), **({"bridge": "bridge_node"} if live else {})}
    env["CAPTURE_WAIT_FOR"] = " ".join(e for r, e in exes.items() if r != "plant")
    p = ros2(env, ros_domain, "launch", "sfc_bringup", "sfc_closed_loop.launch.py",
             *[f"{k}:={v}" for k, v in arguments.items()], "--launch-prefix", capture, timeout=300)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    run = _run_dir(logs)
    assert sorted(f.name for f in out.iterdir()) == sorted(
        [f"{e}.{n}.yaml" for r, e in exes.items() for n in ((1,) if r == "bridge" else (1, 2))])
    assert sorted(f.name for f in run.iterdir()) == sorted(f"{r}.yaml" for r in exes)   # no keys/ left
    values = {r: load_parameter_file(run / f"{r}.yaml")["/**"]["ros__parameters"] for r in exes}
    key = values["plant"]["authority_key_file"]
    assert key == values["mpc"]["authority_key_file"] == str(run / "keys" / "authority.key")
    rings = {r: values[r]["authority_keyring_file"] for r in ("plant", "estimator", "mpc")}
    assert rings == {r: str(run / "keys" / f"{r}.keyring") for r in rings}
    scenario = load_scenario("case_study_1").with_overrides(
        seed=int(arguments["seed"]) if "seed" in arguments else None,
        control_steps=int(arguments["max_steps"]) if "max_steps" in arguments else None)
    spec = closed_loop_graph(scenario, "cqr", record=record, live=live, authority_key_file=key,
                             authority_keyrings=rings)
    assert set(spec.roles) == set(exes)
    for role, exe in exes.items():
        want = {k: list(v) if isinstance(v, tuple) else v for k, v in spec.node(role).parameters.items()}
        assert values[role] == want, role
        files = [out / f"{exe}.1.yaml"] if role == "bridge" else [out / f"{exe}.1.yaml", out / f"{exe}.2.yaml"]
        assert files[-1].read_text() == (run / f"{role}.yaml").read_text()
        if role != "bridge":
            assert files[0].read_text() == Path(f"{INSTALL}/share/sfc_bringup/config/"
                                                f"{exe.split('_')[0]}.yaml").read_text()
        assert params_file_problem(["x", "--ros-args", *[a for f in files for a in ("--params-file", f)]]) is None
    gate = values["plant"]
    listeners = (["sfc_recorder"] if record else []) + (["sfc_foxglove"] if live else [])
    assert gate["startup_outlet_subscriber_nodes"] == ",".join(["sfc_estimator", *listeners])
    assert gate["seed"] == scenario.seed and gate["max_steps"] == scenario.max_steps


def test_launch_file_refuses_what_launch_cannot_read(ros2_cli, ros_domain, tmp_path):
    """A boolean launch cannot read (record:=yes), a step count that is no integer and a key file
    that is not there are refused before any node starts, with an error naming the value; no key is
    left in the run's log directory."""
    env, capture, out, logs = _capture_env(ros2_cli, tmp_path)
    missing = tmp_path / "no" / "authority.key"
    for args, said in ((["record:=yes"], "'yes'"), (["max_steps:=ten"], "max_steps:='ten'"),
                       (["live_port:=x"], "live_port:='x': an integer"),
                       ([f"authority_key_file:={missing}"], str(missing)),
                       # launch keeps an undeclared argument without a word: the launch file refuses it
                       (["max_step:=3"], "unknown launch argument 'max_step' (did you mean 'max_steps'?)")):
        p = ros2(env, ros_domain, "launch", "sfc_bringup", "sfc_closed_loop.launch.py", *args,
                 "--launch-prefix", capture, timeout=300)
        assert p.returncode != 0 and said in p.stdout + p.stderr, (args, p.stdout[-3000:], p.stderr[-3000:])
        assert not list(out.iterdir()), args
    assert not [f for f in logs.rglob("*") if f.suffix in (".key", ".keyring")]


def test_launch_file_refuses_a_controller_it_cannot_start(ros2_cli, ros_domain, tmp_path):
    """A controller value that is neither 'pid' nor PACKAGE/EXECUTABLE, one that is not installed, a
    controller_params that is no parameter file or comes without controller: refused before any node
    starts, in one line naming the argument; no key is left in the run's log directory."""
    env, capture, out, logs = _capture_env(ros2_cli, tmp_path)
    bad = tmp_path / "bad.yaml"
    bad.write_text("[1, 2]\n")
    forms = "'pid' or PACKAGE/EXECUTABLE"
    for args, said in ((["controller:=no/such/thing"], f"launch argument controller:='no/such/thing': {forms}"),
                       (["controller:=%%bad"], f"launch argument controller:='%%bad': {forms}"),
                       (["controller:=no_such_pkg/ctl"], "launch argument controller:='no_such_pkg/ctl': not "
                                                         "installed (package 'no_such_pkg' not found"),
                       (["controller:=pid", f"controller_params:={bad}"],
                        f"launch argument controller_params:='{bad}': "),
                       ([f"controller_params:={bad}"], f"launch argument controller_params:='{bad}' is the "
                                                        "parameter file of controller:=...")):
        p = ros2(env, ros_domain, "launch", "sfc_bringup", "sfc_closed_loop.launch.py", *args,
                 "--launch-prefix", capture, timeout=300)
        text = p.stdout + p.stderr
        lines = [ln for ln in text.splitlines() if said in ln]
        assert p.returncode != 0 and len(lines) == 1 and lines[0].startswith("[ERROR] [launch]"), (args, text[-3000:])
        assert "Traceback" not in text, (args, text[-3000:])
        assert not list(out.iterdir()), args
    assert not [f for f in logs.rglob("*") if f.suffix in (".key", ".keyring")]


def test_launch_ros_writes_the_parameter_files_the_unit_tests_read(ros2_cli, ros_domain, tmp_path):
    """The real launch_ros (``--launch-prefix`` keeps the files it hands each node) writes exactly the
    files in tests/data/ that tests/test_params_files.py reads: the graph's plant values handed to a
    launch_ros ``Node`` as a dict (the authority key's temporary path aside), and a launch file with
    one value of every type."""
    env, capture, out, _ = _capture_env(ros2_cli, tmp_path)
    plant_launch = tmp_path / "plant_dict.launch.py"
    plant_launch.write_text(PLANT_DICT_LAUNCH.format(key=tmp_path / "authority.key"))
    p = ros2(env, ros_domain, "launch", plant_launch, "--launch-prefix", capture, timeout=300)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    # the plant's file as tests/data has it: the same tags and, parameter by parameter, the same
    # lines (the key path aside; a parameter the graph has added or dropped since the copy was
    # taken does not matter)
    got = _yaml_entries((out / "plant_node.2.yaml").read_text())
    want = _yaml_entries(Path(f"{ROOT}/tests/data/launch_ros_params_plant.yaml").read_text())
    assert _tags(got) == _tags(want) == {"!!python/tuple"}
    common = (set(got) & set(want)) - {"authority_key_file"}
    assert len(common) >= 10 and {k: got[k] for k in common} == {k: want[k] for k in common}

    launch_file = tmp_path / "all_types.launch.py"
    launch_file.write_text(ALL_TYPES_LAUNCH.format(capture=capture))
    p = ros2(env, ros_domain, "launch", launch_file, timeout=300)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert (out / "probe.1.yaml").read_text() == \
        Path(f"{ROOT}/tests/data/launch_ros_params_all_types.yaml").read_text()


# --- ros2 run of every installed executable ----------------------------------------------------

def _installed_executables() -> list:
    lib = Path(INSTALL) / "lib"
    return sorted((d.name, f.name) for d in lib.iterdir() if d.is_dir() and d.name.startswith("sfc_")
                  for f in d.iterdir() if os.access(f, os.X_OK) and f.is_file())


def _ros_args(params: dict) -> list:
    from sfc_ros.launcher import ros_args

    return ros_args(params) if params else []


def test_ros2_run_of_every_installed_executable(ros2_cli, tmp_path):
    """``ros2 run <package> <executable>`` of everything under <install>/lib/sfc_*/: each node
    comes onto the graph (``ros2 node list``) and stops with its exit code on Ctrl-C of its process
    group, without a traceback; the one-shot tool (make_reference) runs to its end. All at once,
    each on its own domain."""
    from test_workspace_install import ARGS, NODE_NAMES, PARAMS, SIGINT_CODE

    names = {**NODE_NAMES, "bridge_node": "sfc_foxglove"}
    params = {**PARAMS, "bridge_node": lambda tmp: {"port": 0}}
    one_shot = {"make_reference": lambda tmp, domain: ["--out", f"{tmp}/reference", "--steps", "3",
                                                       "--domain", str(domain)]}
    exes = _installed_executables()
    unknown = [e for _, e in exes if e not in names and e not in one_shot]
    assert not unknown, f"new executables {unknown}: give them their node name here"
    procs = {}
    domains = []
    try:
        for pkg, exe in exes:
            domain = allocate_domain()
            domains.append(domain)
            tmp = tmp_path / exe
            tmp.mkdir()
            if exe in one_shot:
                argv = one_shot[exe](tmp, domain)
            else:
                argv = [*ARGS.get(exe, ()), *_ros_args(params.get(exe, lambda t: {})(str(tmp)))]
            log = open(tmp / "out.log", "w")
            procs[exe] = (domain, log, subprocess.Popen(
                ["ros2", "run", pkg, exe, *argv], env=_env(ros2_cli, domain), stdout=log,
                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True))

        def _seen(exe):
            domain, _, popen = procs[exe]
            end = time.monotonic() + 300
            while time.monotonic() < end and popen.poll() is None:
                p = ros2(ros2_cli, domain, "node", "list", *NO_DAEMON)
                if f"/{names[exe]}" in p.stdout.split():
                    return True
            return False

        with cf.ThreadPoolExecutor(max_workers=4) as pool:
            futures = {exe: pool.submit(_seen, exe) for exe in procs if exe not in one_shot}
            seen = {exe: f.result() for exe, f in futures.items()}
        for exe, (domain, log, popen) in procs.items():
            if exe in one_shot:
                rc = popen.wait(timeout=300)
            else:
                assert seen[exe] and popen.poll() is None, (exe, (tmp_path / exe / "out.log").read_text()[-3000:])
                os.killpg(popen.pid, signal.SIGINT)
                rc = popen.wait(timeout=60)
            out = (tmp_path / exe / "out.log").read_text(errors="replace")
            assert rc == SIGINT_CODE.get(exe, 0), (exe, rc, out[-3000:])
            assert "Traceback" not in out, (exe, out[-3000:])
        assert (tmp_path / "make_reference" / "reference" / "metadata.yaml").is_file()
    finally:
        for exe, (domain, log, popen) in procs.items():
            if popen.poll() is None:
                os.killpg(popen.pid, signal.SIGKILL)
                popen.wait()
            log.close()
        for domain in domains:
            release_domain(domain)


def test_ros2_run_refuses_a_misspelt_parameter(ros2_cli, ros_domain, tmp_path):
    """``ros2 run sfc_plant plant_node --ros-args -p lockstep_timout_s:=3.0`` (rclpy ignores an
    undeclared override) and a params file with a misspelt node key: one line naming the nearest
    parameter or node, exit 2, no traceback."""
    f = tmp_path / "plant.yaml"
    f.write_text("sfc_plnt:\n  ros__parameters:\n    seed: 4\n")
    for args, said in ((["-p", "lockstep_timout_s:=3.0"],
                        "unknown parameter 'lockstep_timout_s' (did you mean 'lockstep_timeout_s'?)"),
                       (["--params-file", str(f)],
                        "node key 'sfc_plnt' applies to no node (did you mean 'sfc_plant'?)")):
        p = ros2(ros2_cli, ros_domain, "run", "sfc_plant", "plant_node", "--ros-args", *args, timeout=120)
        lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
        assert p.returncode == 2 and len(lines) == 1 and said in lines[0], (args, p.returncode, p.stderr[-2000:])
        assert "Traceback" not in p.stdout + p.stderr


# --- ros2 interface show -----------------------------------------------------------------------

def _msg_files() -> dict:
    return {p.stem: p for p in sorted(Path(f"{ROOT}/sfc_interfaces/msg").glob("*.msg"))}


def test_ros2_interface_show_of_every_sfc_message(ros2_cli, ros_domain):
    """``ros2 interface package sfc_interfaces`` lists every message of sfc_interfaces/msg/, and
    ``ros2 interface show`` of each gives every field and constant of its .msg file."""
    p = ros2(ros2_cli, ros_domain, "interface", "package", "sfc_interfaces")
    assert p.returncode == 0, p.stderr
    assert sorted(p.stdout.split()) == sorted(f"sfc_interfaces/msg/{m}" for m in _msg_files())
    with cf.ThreadPoolExecutor(max_workers=4) as pool:
        shown = dict(zip(_msg_files(), pool.map(
            lambda m: ros2(ros2_cli, ros_domain, "interface", "show", f"sfc_interfaces/msg/{m}"), _msg_files())))
    for msg, path in _msg_files().items():
        p = shown[msg]
        assert p.returncode == 0, (msg, p.stderr)
        lines = {" ".join(ln.split("#")[0].split()) for ln in p.stdout.splitlines()}
        for ln in path.read_text().splitlines():
            field = " ".join(ln.split("#")[0].split())
            if field:
                assert field in lines, (msg, field, p.stdout)


# --- the running closed loop under ros2 topic / node / param; then Ctrl-C ----------------------

LIVE_SEED = 7
LIVE_STEPS = 100_000    # far more than the module needs: the loop runs until the Ctrl-C test


class Live:
    def __init__(self, cli, domain, tmp, launch):
        self.cli, self.domain, self.tmp, self.launch = cli, domain, tmp, launch
        self.bag = tmp / "bag"

    def ros2(self, *args, timeout: float = 180.0, attempts: int = 10):
        """``ros2 *args``, again while it says it did not discover the node (a loaded machine)."""
        for _ in range(attempts):
            p = ros2(self.cli, self.domain, *args, timeout=timeout)
            if not any(w in p.stdout + p.stderr for w in UNDISCOVERED):
                break
        return p

    def many(self, calls):
        """Several ``ros2`` calls at once (each is a separate process): their results in order."""
        with cf.ThreadPoolExecutor(max_workers=6) as pool:
            return list(pool.map(lambda args: self.ros2(*args), calls))


@pytest.fixture(scope="module")
def live(ros2_cli, tmp_path_factory):
    """ros2 launch of the closed loop with a step count it does not reach while this module runs,
    stepping (its first outlet measurements seen) before the tests use it."""
    domain = allocate_domain()
    tmp = tmp_path_factory.mktemp("live")
    launch = Launch(ros2_cli, domain, tmp / "launch.log", seed=LIVE_SEED, max_steps=LIVE_STEPS,
                    output_dir=tmp / "bag")
    try:
        ready = launch.wait_for("plant ready", "mpc ready", budget_s=600)
        assert ready, launch.output()[-4000:]
        p = ros2(ros2_cli, domain, "topic", "echo", "--once", *NO_DAEMON, topics.OUTLET, OUTLET_TYPE,
                 timeout=300)
        assert p.returncode == 0 and "d90_m" in p.stdout, (p.stdout, p.stderr, launch.output()[-3000:])
        yield Live(ros2_cli, domain, tmp, launch)
    finally:
        if launch.alive():
            launch.interrupt(2)
            try:
                launch.popen.wait(timeout=120)
            except subprocess.TimeoutExpired:
                launch.kill()
        _stop_daemon(ros2_cli, domain)
        release_domain(domain)


def _node_info(text: str) -> dict:
    """``ros2 node info`` output: {section: {name: type}}."""
    out, section = {}, None
    for ln in text.splitlines():
        if ln.strip().endswith(":") and ln.startswith("  ") and not ln.startswith("    "):
            section = ln.strip()[:-1]
            out[section] = {}
        elif section and ln.startswith("    ") and ": " in ln:
            name, typ = ln.strip().split(": ", 1)
            out[section][name] = typ
    return out


#: what each node of the loop publishes and subscribes to (the topic contract, sfc_contract.topics)
NODE_TOPICS = {
    "/sfc_plant": {"Publishers": {topics.OUTLET: "sfc_interfaces/msg/OutletMeasurement",
                                  topics.PSD: "sfc_interfaces/msg/ParticleSizeDistribution",
                                  topics.FEED: "sfc_interfaces/msg/FeedCondition",
                                  topics.APPLIED_SETPOINT: "sfc_interfaces/msg/FlowSetpoint",
                                  topics.CLOCK: "rosgraph_msgs/msg/Clock",
                                  topics.DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray"},
                   "Subscribers": {topics.SETPOINT: "sfc_interfaces/msg/FlowSetpoint"}},
    "/sfc_estimator": {"Publishers": {topics.NARX_STATE: "sfc_interfaces/msg/NarxState"},
                       "Subscribers": {topics.OUTLET: "sfc_interfaces/msg/OutletMeasurement",
                                       topics.APPLIED_SETPOINT: "sfc_interfaces/msg/FlowSetpoint"}},
    "/sfc_mpc_node": {"Publishers": {topics.SETPOINT: "sfc_interfaces/msg/FlowSetpoint",
                                     topics.MPC_DIAGNOSTICS: "sfc_interfaces/msg/MpcDiagnostics"},
                      "Subscribers": {topics.NARX_STATE: "sfc_interfaces/msg/NarxState"}},
    "/sfc_recorder": {"Subscribers": {topics.OUTLET: "sfc_interfaces/msg/OutletMeasurement",
                                      topics.SETPOINT: "sfc_interfaces/msg/FlowSetpoint",
                                      topics.APPLIED_SETPOINT: "sfc_interfaces/msg/FlowSetpoint"}},
}


def test_ros2_node_list_and_node_info(live):
    """``ros2 node list`` shows the four nodes of the loop; ``ros2 node info`` of each gives its
    publishers and subscriptions of the topic contract and its parameter services."""
    nodes = sorted(GRAPH.values())
    for _ in range(10):         # discovery within the spin time may be partial on a loaded machine
        listed = live.ros2("node", "list", *NO_DAEMON)
        if set(nodes) <= set(listed.stdout.split()):
            break
    assert listed.returncode == 0 and set(nodes) <= set(listed.stdout.split()), listed.stdout
    infos = live.many([("node", "info", n, *NO_DAEMON) for n in nodes])
    for node, p in zip(nodes, infos):
        assert p.returncode == 0, (node, p.stderr)
        info = _node_info(p.stdout)
        for section, wanted in NODE_TOPICS[node].items():
            have = info.get(section, {})
            assert {t: have.get(t) for t in wanted} == wanted, (node, section, p.stdout)
        assert f"{node}/get_parameters" in info.get("Service Servers", {}), (node, p.stdout)


#: the lines ``ros2 topic echo`` prints between messages when its reader lost one (its "A message
#: was lost!!!" notice, whose last line ends in its own "---")
ECHO_LOST_NOTICE = ("A message was lost", "\ttotal count")


def test_ros2_topic_echo_and_hz_of_the_outlet(live):
    """``ros2 topic echo`` prints the outlet measurements as the plant publishes them (steps
    increasing, the six outputs, the stamp on sim time), ``ros2 topic hz`` measures a rate."""
    env = _env(live.cli, live.domain)
    echo = subprocess.Popen(["ros2", "topic", "echo", *NO_DAEMON, topics.OUTLET, OUTLET_TYPE], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                            start_new_session=True)
    hz = subprocess.Popen(["ros2", "topic", "hz", "--window", "5", topics.OUTLET], env=env, text=True,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                          start_new_session=True)
    try:
        docs, text = [], ""
        while len(docs) < 3:
            line = echo.stdout.readline()
            assert line, (text, echo.stderr.read() if echo.poll() is not None else "")
            if line.startswith(ECHO_LOST_NOTICE):
                continue              # echo's own notice (best effort when it started before the plant)
            if line.strip() == "---":
                docs.append(yaml.safe_load(text))
                text = ""
            else:
                text += line
        rate_line = ""
        while "average rate" not in rate_line:
            rate_line = hz.stdout.readline()
            assert rate_line, hz.stderr.read() if hz.poll() is not None else "hz ended"
    finally:
        for p in (echo, hz):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    steps = [d["step"] for d in docs]
    assert steps == sorted(set(steps)), steps
    for d in docs:
        assert set(d) >= {"header", "step", "t_pm_k", "t_tm_k", "c_pm_kgkg", "d10_m", "d50_m", "d90_m",
                          "particle_count"}, d
        assert 0 < d["d10_m"] <= d["d50_m"] <= d["d90_m"] < 1e-2 and 250 < d["t_pm_k"] < 400, d
    # stamped on sim time: the sample time (50 s) per step
    stamps = [d["header"]["stamp"]["sec"] * 10**9 + d["header"]["stamp"]["nanosec"] for d in docs]
    assert [t - stamps[0] for t in stamps] == [50 * 10**9 * (k - steps[0]) for k in steps], (stamps, steps)
    rate = float(rate_line.split("average rate:")[1].split()[0])
    assert rate > 0 and np.isfinite(rate), rate_line


def _config_names(node: str) -> set:
    (body,) = yaml.safe_load(Path(f"{INSTALL}/share/sfc_bringup/config/{node}.yaml").read_text()).values()
    return set(body["ros__parameters"])


def test_ros2_param_list_and_get_of_every_node(live):
    """``ros2 param list`` of each node has every parameter of its sfc_bringup/config file;
    ``ros2 param get`` gives what the launch arguments, the scenario and the config files set
    (the feed schedule: a list launch_ros wrote as !!python/tuple, read by rcl as a double array)."""
    from sfc_contract.scenario import load_scenario

    scenario = load_scenario("case_study_1").with_overrides(seed=LIVE_SEED, control_steps=LIVE_STEPS)
    files = {"/sfc_plant": "plant", "/sfc_estimator": "estimator", "/sfc_mpc_node": "mpc",
             "/sfc_recorder": "recorder"}
    gets = {
        ("/sfc_plant", "feed_schedule_times_s"):
            f"Double values are: {scenario.plant_parameters()['feed_schedule_times_s']!r}",
        ("/sfc_plant", "max_steps"): f"Integer value is: {scenario.max_steps}",
        ("/sfc_estimator", "use_sim_time"): "Boolean value is: True",
        ("/sfc_mpc_node", "model_kind"): "String value is: cqr",
        ("/sfc_recorder", "output_dir"): f"String value is: {live.bag}",
    }
    listed = live.many([("param", "list", n, *NO_DAEMON) for n in files])
    got = live.many([("param", "get", n, name, *NO_DAEMON) for n, name in gets])
    for (node, stem), p in zip(files.items(), listed):
        assert p.returncode == 0, (node, p.stderr)
        names = set(p.stdout.split())
        assert _config_names(stem) | {"use_sim_time"} <= names, (node, _config_names(stem) - names)
    for (node, name), p in zip(gets, got):
        assert p.returncode == 0 and p.stdout.strip() == gets[node, name], (node, name, p.stdout, p.stderr)


#: ``ros2 param set`` on the running loop: (node, parameter, value, the reply's line, the value
#: ``ros2 param get`` gives afterwards). What docs/authority.md says: every parameter is read-only at
#: run time: one with a read-only descriptor refused by rclpy with its reason, every other one (the
#: ones declared writable, use_sim_time, command_mode: that changes only through an operator-signed
#: request) by the node's lock (sfc_ros.params.lock_parameters) with READ_ONLY_REASON.
def _locked(name: str) -> str:
    from sfc_ros.params import READ_ONLY_REASON

    return f"Setting parameter failed: {name}: {READ_ONLY_REASON}"


PARAM_SETS = [
    ("/sfc_plant", "seed", "5", "Setting parameter failed: Trying to set a read-only parameter: seed.",
     f"Integer value is: {LIVE_SEED}"),
    ("/sfc_mpc_node", "model_kind", "nn",
     "Setting parameter failed: Trying to set a read-only parameter: model_kind.", "String value is: cqr"),
    ("/sfc_estimator", "lag", "2", "Setting parameter failed: Trying to set a read-only parameter: lag.",
     None),
    ("/sfc_plant", "command_mode", "manual", _locked("command_mode"), "String value is: controller"),
    # None: the opposite of the value it has, which must stay
    ("/sfc_recorder", "use_sim_time", None, _locked("use_sim_time"), None),
]


def test_ros2_param_set(live):
    """``ros2 param set`` of each row of PARAM_SETS: the reply, then the value ``ros2 param get``
    gives (the rows of one parameter in their order, the parameters side by side)."""
    def apply(rows):
        for node, name, value, reply, after in rows:
            if value is None:
                after = live.ros2("param", "get", node, name, *NO_DAEMON).stdout.strip()
                assert after in ("Boolean value is: True", "Boolean value is: False"), after
                value = "false" if after.endswith("True") else "true"
            p = live.ros2("param", "set", node, name, value, *NO_DAEMON)
            # the reply is one line, on stderr when refused
            assert p.returncode == 0 and (p.stdout + p.stderr).strip() == reply, (node, name, value, p)
            if after is not None:
                p = live.ros2("param", "get", node, name, *NO_DAEMON)
                assert p.stdout.strip() == after, (node, name, p.stdout, p.stderr)

    by_parameter = {}
    for row in PARAM_SETS:
        by_parameter.setdefault(row[:2], []).append(row)
    with cf.ThreadPoolExecutor(max_workers=len(by_parameter)) as pool:
        for f in [pool.submit(apply, rows) for rows in by_parameter.values()]:
            f.result()


def test_ctrl_c_of_ros2_launch(live):
    """Ctrl-C of the launch, twice (SIGINT to its process group, as a terminal sends it): launch
    and every node exit 0 without a traceback and the bag is finalised (complete, with its
    metadata). Last in this module: it ends the loop the tests above use."""
    from sfc_bags.reader import open_bag

    assert live.launch.alive(), live.launch.output()[-3000:]
    live.launch.interrupt(times=2)
    _assert_clean_end(live.launch, live.launch.wait(budget_s=120), interrupted=True)
    live.launch.assert_run_files()          # the keys removed at Ctrl-C as well
    assert (live.bag / "metadata.yaml").is_file()
    reader = open_bag(live.bag)
    assert not reader.truncated, reader.problem
    outlet = [m.step for _, m in reader.decoded([topics.OUTLET])]
    assert len(outlet) >= 3 and outlet == list(range(len(outlet))), outlet[:5]
    assert "wrote" in live.launch.output()          # the recorder's closing line

