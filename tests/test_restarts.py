"""Crash and restart (sfc_contract.graph RestartPolicy, sfc_experiments.api's supervision): the
policy's arithmetic, the restart's cost read from a bag (sfc_experiments.completeness), the
verdict that names restarts, and -- through the real node graph -- ``sfc run --kill ROLE:STEP``:
the MPC and the estimator SIGKILLed mid-run come back and the run completes; the plant comes back
from its checkpoint and the bag's outlets are those of the same run uninterrupted. The MPC case
also under ``ros2 launch`` (launch_ros respawn)."""
from __future__ import annotations

import math
import os
import subprocess
import sys

import pytest
from conftest import ROOT
from test_completeness import write_run

from sfc_contract.graph import RESTART_POLICIES, RestartPolicy

SFC = os.path.join(ROOT, "bin", "sfc")


# ------------------------------------------------------------------------------ the policy
def test_policy_allows_at_most_n_restarts_in_a_window():
    p = RestartPolicy(restart=True, delay_s=0.0, max_restarts=2, window_s=100.0)
    assert p.allows([], 0.0)
    assert p.allows([10.0], 20.0)
    assert not p.allows([10.0, 20.0], 30.0)          # two in the last 100 s
    assert p.allows([10.0, 20.0], 115.0)             # the first has left the window
    assert not RestartPolicy(restart=False).allows([], 0.0)
    with pytest.raises(ValueError):
        RestartPolicy(restart=True, delay_s=-1.0)


def test_which_roles_restart():
    """The MPC (or a user's controller in its place), the estimator and the bridge come back; the
    plant (from its checkpoint) and the recorder (into the same bag) too, under ``sfc run`` only,
    which keeps their state (no launch respawn); the open loop does not (its one plan is the run)."""
    assert {r for r, p in RESTART_POLICIES.items() if p.restart} == {"mpc", "controller", "estimator", "plant",
                                                                     "recorder", "bridge"}
    assert {r for r, p in RESTART_POLICIES.items() if p.restart and p.launch_respawn} == {"mpc", "controller",
                                                                                          "estimator", "bridge"}
    # the delay outlasts the short DDS lease of fastdds_restartable.xml (its ghost must be gone)
    text = open(os.path.join(ROOT, "sfc_bringup", "config", "fastdds_restartable.xml")).read()
    assert "<leaseDuration><sec>4</sec>" in text
    assert all(p.delay_s > 4.0 for p in RESTART_POLICIES.values() if p.restart)


# ------------------------------------------------------------------------------ the cost, from the bag
def test_held_steps_while_the_restarted_mpc_was_away_are_its_cost(tmp_path, ros_available):
    from sfc_experiments.completeness import check_bag

    away = {("/sfc/mpc/diagnostics", k) for k in (5, 6)}
    write_run(tmp_path / "b", 12, drop=away, held=(5, 6), diagnostics=True)
    without = check_bag(tmp_path / "b", 12)
    assert without.restart_held == [] and without.restart_gaps == {}
    c = check_bag(tmp_path / "b", 12, restarts={"mpc": 1})
    assert c.complete and c.restart_gaps == {"mpc": [(5, 6)]} and c.restart_held == [5, 6]
    assert c.restart_lines() == ["mpc away for step(s) 5-6"]


def test_more_gaps_than_restarts_excuse_nothing(tmp_path, ros_available):
    from sfc_experiments.completeness import check_bag

    away = {("/sfc/mpc/diagnostics", k) for k in (3, 8)}
    write_run(tmp_path / "b", 12, drop=away, held=(3, 8), diagnostics=True)
    assert check_bag(tmp_path / "b", 12, restarts={"mpc": 1}).restart_held == []
    assert check_bag(tmp_path / "b", 12, restarts={"mpc": 2}).restart_held == [3, 8]
    # a bag without the MPC's diagnostics at all: no step of it is a restart's gap
    write_run(tmp_path / "nodiag", 12, held=(3,))
    assert check_bag(tmp_path / "nodiag", 12, restarts={"mpc": 1}).restart_held == []


def test_missing_states_while_the_restarted_estimator_was_away_are_excused(tmp_path, ros_available):
    from sfc_experiments.completeness import check_bag

    away = {("/sfc/estimator/narx_state", k) for k in (4, 5, 6)} | {("/sfc/mpc/diagnostics", k) for k in (4, 5, 6)}
    write_run(tmp_path / "b", 12, drop=away, held=(4, 5), diagnostics=True)
    assert not check_bag(tmp_path / "b", 12).complete
    c = check_bag(tmp_path / "b", 12, restarts={"estimator": 1})
    assert c.complete, c.lines()
    assert c.restart_gaps == {"estimator": [(4, 6)]} and c.restart_held == [4, 5]


def test_the_verdict_names_restarts_and_accepts_only_their_held_steps():
    from sfc_experiments.verdict import judge

    v = judge({"applied_hold_steps": 2, "restart_held_steps": 2}, restarts=("mpc died (killed by SIGKILL) ...",))
    assert v.accepted and v.restart_held_steps == 2
    assert v.notes() == ("restart: mpc died (killed by SIGKILL) ...",
                         "2 step(s) held while a restarted node was away (accepted)")
    v = judge({"applied_hold_steps": 3, "restart_held_steps": 2}, restarts=("mpc ...",))
    assert not v.accepted and "1 step(s) held the previous setpoint" in v.reason
    assert "besides 2 while a restarted node was away" in v.reason


# ------------------------------------------------------------------------------ sfc run --kill
def _run(tmp_path, domain, *args, steps=30, timeout=600):
    out = tmp_path / "bag"
    p = subprocess.run([SFC, "run", "--model", "nn", "--steps", str(steps), "--out", str(out),
                        "--domain-id", str(domain), *args], capture_output=True, text=True, timeout=timeout)
    return p, out


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory, ros_available):
    """The run the killed ones are compared with: the same command, no kill (same seed)."""
    from sfc_ros.launcher import allocate_domain, release_domain

    domain = allocate_domain()
    try:
        p, bag = _run(tmp_path_factory.mktemp("uninterrupted"), domain)
    finally:
        release_domain(domain)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return bag


def _no_nan(values):
    return tuple("nan" if math.isnan(v) else v for v in values)


def _states(bag):
    """Step -> the NARX state the estimator released for it (the signature aside)."""
    from sfc_bags.reader import open_bag

    out = {}
    for _, m in open_bag(bag).decoded(["/sfc/estimator/narx_state"]):
        row = (_no_nan(m.y_history), _no_nan(m.u_history), m.w_cryst, m.valid)
        assert out.setdefault(m.step, row) == row, f"state of step {m.step} released twice, differently"
    return out


@pytest.mark.ros
@pytest.mark.parametrize("role", ["mpc", "estimator"])
def test_a_killed_mpc_or_estimator_comes_back_and_the_run_completes(tmp_path, ros_domain, role, uninterrupted):
    """SIGKILL at step 12 of 34: the run goes on to its end, exit 0 (a loaded machine included: the
    held steps of the restart are its cost, accepted), the restart is named on stdout and in the
    bag's metadata, the bag is complete, and the role's second process answered the steps after.
    The MPC's case runs as a user who kills it during ``make demo`` would see it: ``sfc sweep
    --case-study 1`` goes on, prints Table 2 and names the restart under it. The restarted
    estimator primes from the plant's history: the states it releases, and so the whole run's
    outlets, are those of the run without the kill."""
    from sfc_bags.reader import open_bag

    if role == "mpc":
        p = subprocess.run([SFC, "sweep", "--case-study", "1", "--models", "nn", "--steps", "30", "--kill",
                            "mpc:12", "--out-dir", str(tmp_path / "sweep"), "--domain-id", str(ros_domain)],
                           capture_output=True, text=True, timeout=600)
        bag = tmp_path / "sweep" / "nn"
        table_at = p.stdout.find("steps violating d90")
        assert table_at > 0 and "NN: restart: mpc died (killed by SIGKILL)" in p.stdout[table_at:], p.stdout[-3000:]
    else:
        p, bag = _run(tmp_path, ros_domain, "--kill", f"{role}:12")
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "Traceback" not in p.stderr
    assert f"--kill {role}:12: {role} (pid" in p.stdout and "SIGKILLed at step 12" in p.stdout
    assert f"restart: {role} died (killed by SIGKILL)" in p.stdout
    reader = open_bag(bag)
    assert reader.run_end["end"] == "completed" and reader.run_end["verdict"] == "accepted"
    assert [r.split(" died")[0] for r in reader.run_end["restarts"]] == [role]
    # two processes signed the role's output: the sequence restarts from the wall clock
    topic = "/sfc/mpc/diagnostics" if role == "mpc" else "/sfc/estimator/narx_state"
    seqs = [(m.step, m.signer_sequence) for _, m in reader.decoded([topic])]
    jumps = [k for (_, a), (k, b) in zip(seqs, seqs[1:]) if b - a > 1_000_000]
    assert len(jumps) == 1 and jumps[0] >= 12, seqs
    assert max(k for k, _ in seqs) >= 33           # the second one answered to the end
    # the restarted node said so on /rosout, which the bag holds
    node_name = {"mpc": "sfc_mpc_node", "estimator": "sfc_estimator"}[role]
    said = [m.msg for _, m in reader.decoded(["/rosout"]) if m.name == node_name and "restarted" in m.msg]
    assert said and said[0].startswith("restarted (incarnation 1) by its supervisor"), said
    if role == "estimator":
        primed = [m.msg for _, m in reader.decoded(["/rosout"]) if m.name == node_name and "primed" in m.msg]
        assert len(primed) == 1 and int(primed[0].rsplit("newest step ", 1)[1]) >= 12, primed
        got, want = _states(bag), _states(uninterrupted)
        assert got == want, (primed, [(k, got.get(k), want.get(k)) for k in sorted(want) if got.get(k) != want[k]][:2])
        assert _outlets(bag) == _outlets(uninterrupted)


def _outlets(bag):
    """Step -> what the plant measured at it (the signature aside: a new process signs anew)."""
    from sfc_bags.reader import open_bag

    out = {}
    for _, m in open_bag(bag).decoded(["/sfc/plant/outlet"]):
        row = (m.header.stamp.sec, m.header.stamp.nanosec, m.t_pm_k, m.t_tm_k, m.c_pm_kgkg, m.d10_m,
               m.d50_m, m.d90_m, m.particle_count)
        assert out.setdefault(m.step, row) == row, f"step {m.step} published twice, differently"
        out[m.step] = row
    return out


@pytest.mark.ros
def test_a_killed_plant_resumes_from_its_checkpoint_and_loses_no_plant_time(tmp_path, ros_domain, uninterrupted):
    """SIGKILL of the plant at step 12 of 34: ``sfc run`` restarts it, it resumes from its
    checkpoint (the step it had reached, not a new steady state), the run completes with the
    restart named, and every outlet in the bag equals the same run's without the kill (same seed):
    a restart costs wall time, not plant time."""
    from sfc_bags.reader import open_bag

    p, bag = _run(tmp_path, ros_domain, "--kill", "plant:12")
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "restart: plant died (killed by SIGKILL)" in p.stdout, p.stdout[-3000:]
    reader = open_bag(bag)
    assert reader.run_end["end"] == "completed" and reader.run_end["verdict"] == "accepted"
    assert [r.split(" died")[0] for r in reader.run_end["restarts"]] == ["plant"]
    said = [m.msg for _, m in reader.decoded(["/rosout"]) if m.name == "sfc_plant" and "resumed" in m.msg]
    assert len(said) == 1 and said[0].startswith("resumed from the checkpoint at step "), said
    killed, reference = _outlets(bag), _outlets(uninterrupted)
    assert sorted(killed) == list(range(len(reference))) and len(killed) > 30
    assert killed == reference
    assert _states(bag) == _states(uninterrupted)


def _answers(bag):
    """Step -> the flows the plant applied at it (the signature aside)."""
    from sfc_bags.reader import open_bag

    out = {}
    for _, m in open_bag(bag).decoded(["/sfc/plant/applied_setpoint"]):
        out.setdefault(m.step, (m.q_pm_m3s, m.q_air_m3s, m.q_tm_m3s, m.source, m.held))
    return out


@pytest.mark.ros
def test_a_killed_recorder_continues_the_same_bag_and_loses_no_sample(tmp_path, ros_domain, uninterrupted):
    """SIGKILL of the recorder at step 12 of 34: ``sfc run`` restarts it, the new one continues the
    same bag (one file, finalised: every tool reads it) and takes what was published while no
    recorder ran from the writers' history: the bag is complete, and its outlets, NARX states and
    applied setpoints are those of the run without the kill."""
    from sfc_bags.reader import open_bag

    p, bag = _run(tmp_path, ros_domain, "--kill", "recorder:12")
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "restart: recorder died (killed by SIGKILL)" in p.stdout, p.stdout[-3000:]
    reader = open_bag(bag)
    assert reader.complete and not reader.truncated
    assert reader.run_end["end"] == "completed" and reader.run_end["verdict"] == "accepted"
    assert [r.split(" died")[0] for r in reader.run_end["restarts"]] == ["recorder"]
    custom = reader.metadata["custom_data"]
    assert custom["sfc_recorder_restarts"] == "1" and "continued by a restarted recorder" in custom[
        "sfc_recorder_restart_1"]
    assert sorted(p.name for p in bag.iterdir() if p.is_file()) == ["bag_0.mcap", "metadata.yaml"]
    said = [m.msg for _, m in reader.decoded(["/rosout"]) if m.name == "sfc_recorder" and "continued" in m.msg]
    assert len(said) == 1 and "from the writers' history written" in said[0], said
    assert _outlets(bag) == _outlets(uninterrupted)
    assert _states(bag) == _states(uninterrupted)
    assert _answers(bag) == _answers(uninterrupted)


@pytest.mark.ros
def test_a_killed_bridge_comes_back_on_its_port_and_a_viewer_reconnects(tmp_path, ros_domain):
    """SIGKILL of the Foxglove bridge at step 5 of ``sfc run --live``: it is restarted on the same
    port, a viewer that connects again receives the outlets, and the run completes."""
    import select
    import socket
    import time

    from sfc_foxglove.wsclient import FoxgloveClient

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "bag"
    proc = subprocess.Popen([SFC, "run", "--model", "nn", "--steps", "150", "--out", str(out), "--live",
                             "--live-port", str(port), "--kill", "bridge:5", "--domain-id", str(ros_domain)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen, got = "", 0
    try:
        deadline = time.monotonic() + 300
        while "restart: bridge died" not in seen:
            assert proc.poll() is None and time.monotonic() < deadline, seen[-3000:]
            if select.select([proc.stdout], [], [], 1.0)[0]:
                seen += proc.stdout.readline()
        client = None
        while client is None and time.monotonic() < deadline:   # the new bridge starts listening
            try:
                client = FoxgloveClient(f"ws://127.0.0.1:{port}", open_timeout=2.0)
            except OSError:
                time.sleep(0.2)
        assert client is not None, f"no bridge on port {port} after its restart"
        with client:
            client.subscribe(["/sfc/plant/outlet"])
            client.run_until(lambda c: c.counts.get("/sfc/plant/outlet", 0) >= 3, 120.0)
            got = client.counts.get("/sfc/plant/outlet", 0)
        rest, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert got >= 3, f"the reconnected viewer got {got} outlets"
    assert proc.returncode == 0, (seen + rest)[-3000:] + err[-3000:]


@pytest.mark.ros
@pytest.mark.slow       # 32 runs, ~12 min: the whole matrix (make bench has it with the CQR MPC)
def test_the_kill_matrix(tmp_path, ros_available):
    """Each role SIGKILLed at start-up, mid-run and in the last steps, two seeds: every run
    completes, its verdict accepts it and names the restart, the bag misses no sample; for every
    role but the MPC the outlets, NARX states and applied setpoints are those of the run without
    the kill (the MPC's held steps change the flows after it)."""
    from sfc_bench.restarts import kill_matrix

    cases = kill_matrix("nn", steps=20, seeds=(1, 2), tmp=str(tmp_path))
    assert len(cases) == 2 * 5 * 3
    bad = [c.line() for c in cases if not (c.exit_code == 0 and c.accepted and c.named and c.samples_lost == 0)]
    bad += [c.line() for c in cases if c.role != "mpc"
            and (c.outlets_differing, c.states_differing, c.answers_differing) != (0, 0, 0)]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("kill,problem", [
    ("mpc", "--kill mpc: ROLE:STEP"),
    ("mpc:x", "--kill mpc:x: ROLE:STEP"),
    ("operator:3", "--kill operator:3: no 'operator' node in this run"),
    ("mpc:40", "--kill mpc:40: step 40 is not a step of this run before its last"),
])
def test_a_kill_that_cannot_happen_is_refused_before_any_node(tmp_path, kill, problem):
    p, bag = _run(tmp_path, 0, "--kill", kill, steps=30, timeout=120)
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().count("\n") == 0 and problem in p.stderr, p.stderr
    assert not bag.exists() and not (tmp_path / "bag.logs").exists()


def test_kill_is_in_sfc_run_help():
    p = subprocess.run([sys.executable, "-m", "sfc_cli", "run", "--help"], capture_output=True, text=True,
                       cwd=ROOT, env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    assert "--kill ROLE:STEP" in p.stdout, p.stdout + p.stderr

