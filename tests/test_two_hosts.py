"""Two hosts: the plant and the recorder in one network namespace, the estimator and the MPC in
another, a veth pair between them, DDS over UDP only (sfc_cli.two_hosts, `sfc run --two-hosts`).

Case study 1 across the link gives the applied setpoints of one host, bit for bit, without loss and
at 30 % packet loss both ways (the shipped Fast DDS profile: no missed step); the namespaces, the
veth pair and the loss rules are gone at the end, also when the body fails. Faults are scheduled
at the plant's steps (sfc_cli.two_hosts_run): one at or after the run's last step is refused
before any node starts, one the run ends before it has happened in full rejects the run. The
namespaces need root (CI runs as root); elsewhere those tests skip and say why, the parsing and
the refusals run anyway. The figures (steps per 10 s with and without loss, the outage's held
steps) are benchmarks: sfc_bench/sfc_bench/two_hosts.py.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import time

import pytest
from conftest import ROOT
from support.nodes import scenario_file

from sfc_cli import two_hosts
from sfc_cli.two_hosts_run import parse_faults
from sfc_contract.paths import bringup_file
from sfc_contract.scenario import load_scenario
from sfc_experiments import Exit, judge

SFC = os.path.join(ROOT, "bin", "sfc")
WHY = two_hosts.unavailable()
needs_root = pytest.mark.skipif(bool(WHY), reason=f"two hosts: {WHY}")

STEPS, SWITCH, SEED = 12, 4, 3


def sfc_run(out, domain, *extra, steps=STEPS, switch=SWITCH, check=True, timeout=900):
    """`sfc run` of case study 1 shortened to ``steps`` control steps; (process, KPIs or None)."""
    os.makedirs(os.path.dirname(out), exist_ok=True)
    scenario = scenario_file(os.path.dirname(out), switch, name=f"short_{os.path.basename(out)}")
    proc = subprocess.run([SFC, "run", "--model", "cqr", "--steps", str(steps), "--scenario", scenario,
                           "--seed", str(SEED), "--domain-id", str(domain), "--out", out, "--json", "--quiet",
                           *extra], capture_output=True, text=True, timeout=timeout)
    if check:
        assert proc.returncode == 0 or discovery_lag_alarm_only(proc), proc.stdout[-3000:] + proc.stderr[-3000:]
    kpis = None
    if "{" in proc.stdout:
        kpis = json.loads(proc.stdout[proc.stdout.index("{"): proc.stdout.rindex("}") + 1])
    return proc, kpis


def discovery_lag_alarm_only(proc) -> bool:
    """Exit 4 whose only alarms are 'unknown publisher at gid ...': on a lossy link a writer's
    endpoint is discovered before its participant's node names arrive, and the input / command
    authority (sfc_experiments.alarms) counts that moment as an alarm. A known interaction of the alarms
    with discovery across a link (docs/deployment.md), not a fault of the loop, which the callers
    check on its own (applied setpoints, misses)."""
    alarms = [ln for ln in proc.stderr.splitlines() if "ALARM" in ln]
    return proc.returncode == 4 and bool(alarms) and all("unknown publisher at gid" in ln for ln in alarms)


def series(bag, topic, fields):
    from sfc_bags.reader import open_bag

    return [tuple(getattr(m, f) for f in fields) for _raw, m in open_bag(bag).decoded([topic])]


APPLIED = ("step", "q_pm_m3s", "q_air_m3s", "q_tm_m3s", "source", "held")
OUTLET = ("step", "t_pm_k", "t_tm_k", "c_pm_kgkg", "d10_m", "d50_m", "d90_m")


def node_logs(bag):
    logs = bag + ".logs"
    return {f: open(os.path.join(logs, f), errors="replace").read() for f in os.listdir(logs)
            if f.endswith(".log")}


@pytest.fixture(scope="module")
def one_host(tmp_path_factory):
    """The reference: the same short case study on one host."""
    from sfc_ros.launcher import allocate_domain, release_domain

    domain = allocate_domain()
    try:
        out = str(tmp_path_factory.mktemp("one_host") / "bag")
        _proc, kpis = sfc_run(out, domain)
    finally:
        release_domain(domain)
    return out, kpis


@needs_root
def test_namespaces_veth_loss_rules_and_teardown():
    with two_hosts.TwoHosts(profile="") as hosts:
        names = two_hosts.list_namespaces()
        assert hosts.ns["a"] in names and hosts.ns["b"] in names
        for side, peer in (("a", "b"), ("b", "a")):
            addrs = subprocess.run(["ip", "-n", hosts.ns[side], "-4", "-o", "addr"], capture_output=True,
                                   text=True, check=True).stdout
            assert f"{two_hosts.ADDRESSES[side]}/{two_hosts.PREFIX_LEN}" in addrs
            assert two_hosts.ADDRESSES[peer] not in addrs
            assert {line.split()[1] for line in addrs.splitlines()} == {"lo", hosts.dev[side]}
            routes = subprocess.run(["ip", "-n", hosts.ns[side], "-4", "route"], capture_output=True,
                                    text=True, check=True).stdout
            assert "default" not in routes, routes            # nothing leaves the namespaces
        tool = two_hosts.loss_tool()
        if tool:
            hosts.set_loss(30)
            if tool == "nft":
                rules = subprocess.run(["ip", "netns", "exec", hosts.ns["a"], "nft", "list", "ruleset"],
                                       capture_output=True, text=True, check=True).stdout
                assert "numgen random mod 10000 < 3000 drop" in rules and hosts.dev["a"] in rules
            hosts.set_loss(0)
            if tool == "nft":
                rules = subprocess.run(["ip", "netns", "exec", hosts.ns["a"], "nft", "list", "ruleset"],
                                       capture_output=True, text=True, check=True).stdout
                assert "numgen" not in rules
        with pytest.raises(ValueError):
            hosts.set_loss(100)
        hosts.link(False)
        state = subprocess.run(["ip", "-n", hosts.ns["b"], "-o", "link", "show", hosts.dev["b"]],
                               capture_output=True, text=True, check=True).stdout
        assert "state DOWN" in state
        made = dict(hosts.ns)
    left = two_hosts.list_namespaces()
    assert made["a"] not in left and made["b"] not in left
    # a failing body: still torn down
    with pytest.raises(RuntimeError, match="boom"):
        with two_hosts.TwoHosts() as hosts:
            made = dict(hosts.ns)
            raise RuntimeError("boom")
    left = two_hosts.list_namespaces()
    assert made["a"] not in left and made["b"] not in left


@needs_root
def test_stale_namespace_sweep():
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = f"{two_hosts.NS_PREFIX}{dead.pid}-dead00-a"
    mine = f"{two_hosts.NS_PREFIX}{os.getpid()}-live00-a"
    subprocess.run(["ip", "netns", "add", stale], check=True)
    subprocess.run(["ip", "netns", "add", mine], check=True)
    try:
        gone = two_hosts.sweep_stale()
        left = two_hosts.list_namespaces()
        assert stale in gone and stale not in left
        assert mine in left                       # its creator (this process) still runs
    finally:
        for ns in (stale, mine):
            subprocess.run(["ip", "netns", "delete", ns], capture_output=True)


@needs_root
@pytest.mark.parametrize("discovery", two_hosts.DISCOVERY)
def test_lockstep_loop_across_the_link_each_node_in_its_namespace(ros_domain, discovery):
    """plant (A) -> estimator, responder (B) -> plant: every step answered across the veth, each
    process in its side's namespace with UDPv4 only and the shipped profile read without error;
    discovery by multicast on the subnet or by static unicast peers. The UDP ports the nodes bind
    are those of the RTPS port formula (docs/deployment.md)."""
    from sfc_bench.graph import PLANT_COMMON, _plant_report

    from sfc_ros.launcher import Graph

    logs = tempfile.mkdtemp(prefix="sfc-two-hosts-")
    with two_hosts.TwoHosts(discovery=discovery) as hosts, Graph(ros_domain, logs) as graph:
        est = graph.start("estimator", "sfc_estimator", "estimator_node", {"use_sim_time": True},
                          params_files=[str(bringup_file("config", "estimator.yaml"))],
                          **hosts.placement("estimator"))
        resp = graph.start("responder", "sfc_testing", "responder",
                           {"trigger": "narx_state", "source": "mpc", "use_sim_time": True},
                           **hosts.placement("responder"))
        plant = graph.start("plant", "sfc_plant", "plant_node",
                            dict(PLANT_COMMON, max_steps=20, mode="lockstep", lockstep_timeout_s=30.0,
                                 startup_timeout_s=120.0, startup_min_input_subscribers=1),
                            params_files=[str(bringup_file("config", "plant.yaml"))],
                            **hosts.placement("plant"))
        for node, side in ((est, "b"), (resp, "b"), (plant, "a")):
            wanted = os.stat(f"/run/netns/{hosts.ns[side]}").st_ino
            deadline = time.monotonic() + 30        # `ip netns exec` enters the namespace, then execs
            while os.path.basename(os.readlink(f"/proc/{node.pid}/exe")) == "ip" and time.monotonic() < deadline:
                time.sleep(0.05)
            assert os.stat(f"/proc/{node.pid}/ns/net").st_ino == wanted
            # the exec's new image shows in exe before its environment is set up: read until it is
            environ = [b""]
            while environ == [b""] and time.monotonic() < deadline:
                environ = open(f"/proc/{node.pid}/environ", "rb").read().split(b"\0")
                time.sleep(0.02)
            assert b"FASTDDS_BUILTIN_TRANSPORTS=UDPv4" in environ
            assert (b"ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET" in environ if discovery == "subnet" else
                    b"ROS_STATIC_PEERS=" + two_hosts.ADDRESSES["a" if side == "b" else "b"].encode() in environ)
        report = _plant_report(plant, 300)
        bound = subprocess.run(["ip", "netns", "exec", hosts.ns["b"], "ss", "-uln"], capture_output=True,
                               text=True).stdout
        stats = subprocess.run(["ip", "-n", hosts.ns["a"], "-s", "-o", "link", "show", hosts.dev["a"]],
                               capture_output=True, text=True, check=True).stdout
    assert report["steps"] == 20 and report["misses"] == 0, plant.tail()
    rx_bytes = int(stats.split("RX:")[1].split("\\")[1].split()[0])
    assert rx_bytes > 10_000, stats                 # the answers did come over the veth
    if bound:   # host B: two participants (estimator, responder), ids 0 and 1
        ports = two_hosts.rtps_ports(ros_domain, 2)
        listening = {int(line.split()[3].rsplit(":", 1)[1]) for line in bound.splitlines()[1:] if line.split()}
        wanted = set(ports["discovery_unicast"] + ports["user_unicast"])
        if discovery == "subnet":
            wanted.add(ports["discovery_multicast"])
        assert wanted <= listening, (sorted(wanted), sorted(listening))
    for node in graph.nodes:
        assert "XMLPARSER" not in node.output(), node.tail()


@needs_root
def test_case_study_across_two_hosts_gives_the_applied_setpoints_of_one(tmp_path, ros_domain, one_host):
    ref, ref_kpis = one_host
    out = str(tmp_path / "two_hosts")
    _proc, kpis = sfc_run(out, ros_domain, "--two-hosts")
    assert kpis["complete"] is True and kpis["steps"] == ref_kpis["steps"] == STEPS
    assert series(out, "/sfc/plant/applied_setpoint", APPLIED) == series(ref, "/sfc/plant/applied_setpoint", APPLIED)
    assert series(out, "/sfc/plant/outlet", OUTLET) == series(ref, "/sfc/plant/outlet", OUTLET)
    assert not any(r[-1] for r in series(out, "/sfc/plant/applied_setpoint", APPLIED))    # nothing held
    for name, text in node_logs(out).items():
        assert "XMLPARSER" not in text, name
    left = [ns for ns in two_hosts.list_namespaces() if ns.startswith(f"{two_hosts.NS_PREFIX}")]
    assert not [ns for ns in left if ns.split("-")[1] == str(os.getpid())]


@needs_root
@pytest.mark.slow       # 25 s; the default suite keeps the loop across the link and the fault checks
@pytest.mark.skipif(not two_hosts.loss_tool(), reason="packet loss needs nftables or iptables "
                                                       "(apt-get install nftables)")
def test_thirty_percent_loss_both_ways_misses_no_step(tmp_path, ros_domain, one_host):
    """With the shipped profile the loop loses no step at 30 % loss: the applied setpoints are
    those of one host, bit for bit."""
    ref, _ = one_host
    out = str(tmp_path / "loss30")
    _proc, kpis = sfc_run(out, ros_domain, "--two-hosts", "--loss", "30")
    assert kpis["complete"] is True
    applied = series(out, "/sfc/plant/applied_setpoint", APPLIED)
    assert not any(r[-1] for r in applied), "a held (missed) step"
    assert applied == series(ref, "/sfc/plant/applied_setpoint", APPLIED)
    assert "misses 0, refused 0" in node_logs(out)["plant.log"]


def test_rtps_ports_follow_the_well_known_formula():
    assert two_hosts.rtps_ports(0, 2) == {"discovery_multicast": 7400, "user_multicast": 7401,
                                          "discovery_unicast": [7410, 7412], "user_unicast": [7411, 7413]}
    assert two_hosts.rtps_ports(42, 1)["discovery_multicast"] == 7400 + 250 * 42
    with pytest.raises(ValueError):
        two_hosts.rtps_ports(233, 1)


def test_fault_options_need_two_hosts(tmp_path):
    proc = subprocess.run([SFC, "run", "--loss", "10", "--out", str(tmp_path / "x")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == Exit.CONFIG and "--two-hosts" in proc.stderr, proc.stderr
    proc = subprocess.run([SFC, "run", "--two-hosts", "--link-down", "soon", "--out", str(tmp_path / "y")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == Exit.CONFIG and "STEP:DURATION_S" in proc.stderr, proc.stderr
    assert not os.path.lexists(tmp_path / "x") and not os.path.lexists(tmp_path / "y")


def test_faults_are_scheduled_at_plant_steps_or_in_wall_seconds_with_their_unit():
    (down,) = parse_faults(link_down="5:20")
    assert (down.action, down.at_step, down.at_s, down.duration_s) == ("link_down", 5, None, 20.0)
    assert down.option == "--link-down 5:20"
    (down,) = parse_faults(link_down="2.5s:20s")                   # the older schedule, its unit written
    assert (down.at_step, down.at_s, down.duration_s) == (None, 2.5, 20.0)
    down, kill = parse_faults(link_down="0:1", kill_side="B:7")
    assert (kill.action, kill.side, kill.at_step, kill.at_s) == ("kill_side", "b", 7, None)
    assert parse_faults(kill_side="a:3s")[0].at_s == 3.0 and parse_faults() == ()
    for link_down, kill_side, form in [("5.5:20", "", "STEP:DURATION_S"), ("soon", "", "STEP:DURATION_S"),
                                       ("5", "", "STEP:DURATION_S"), ("-1:20", "", "STEP:DURATION_S"),
                                       ("5:0", "", "DURATION_S > 0"), ("", "c:5", "a:STEP or b:STEP"),
                                       ("", "b:-1", "a:STEP or b:STEP"), ("", "b", "a:STEP or b:STEP")]:
        with pytest.raises(ValueError, match=re.escape(form)):
            parse_faults(link_down, kill_side)


def test_a_fault_at_or_after_the_last_step_is_refused_before_any_node_starts(tmp_path):
    """3 control steps after 4 warm-up samples: the plant publishes steps 0 .. 6 and ends at 6, so
    a fault at step 6 or later could not happen: exit 2 with the reason, before any namespace or
    output."""
    for option in (["--link-down", "6:20"], ["--kill-side", "b:40"]):
        out = tmp_path / option[0].strip("-")
        proc = subprocess.run([SFC, "run", "--model", "cqr", "--steps", "3", "--two-hosts", *option,
                               "--out", str(out)], capture_output=True, text=True, timeout=300)
        assert proc.returncode == Exit.CONFIG, proc.stdout[-2000:] + proc.stderr[-2000:]
        step = option[1].split(":")[1 if option[0] == "--kill-side" else 0]
        assert (f"{option[0]} {option[1]}: step {step} is not a step of this run before its last, 6 "
                "(4 warm-up + 3 control samples: steps 0 .. 6)") in proc.stderr, proc.stderr
        assert "the fault could not happen" in proc.stderr and not os.path.lexists(out)


def test_a_fault_the_run_did_not_complete_rejects_it_with_exit_3():
    line = "--link-down 8:600: the link was still down when the run ended at step 10, 2.1 s into its 600 s"
    v = judge({}, unfinished_faults=(line,))
    assert not v.accepted and v.exit_code == Exit.REJECTED
    assert v.reason == f"1 fault(s) asked for did not happen in full: {line}"
    assert v.to_dict()["unfinished_faults"] == [line] and judge({}).to_dict()["unfinished_faults"] == []
    assert judge({}, allow_holds=True, allow_incomplete=True, unfinished_faults=(line,)).exit_code == Exit.REJECTED
    lost = judge(controller_lost="plant: lost", unfinished_faults=(line,))
    assert [c for c, _ in lost.reasons] == [Exit.CONTROLLER_LOST, Exit.REJECTED]


@needs_root
@pytest.mark.slow       # 36 s; the faults at or after the last step are refused up front in the default suite
def test_faults_the_run_ends_before_are_errors_the_run_reports(tmp_path, ros_domain):
    """The link down at step 5 for 600 s and host B killed 600 s after step 0, in a run whose last
    step is 9 (4 warm-up + 6 control steps, the plant waiting 1 s per step): the run ends with the
    link still down and host B alive; it says so for each, and its verdict rejects it (exit 3)
    although holds and an incomplete bag are allowed. The step watcher on host A saw the steps."""
    out = str(tmp_path / "cut_short")
    proc, kpis = sfc_run(out, ros_domain, "--two-hosts", "--link-down", "5:600", "--kill-side", "b:600s",
                         "--lockstep-timeout", "1", "--allow-holds", "--allow-incomplete", steps=6, check=False)
    said = proc.stdout[-3000:] + proc.stderr[-3000:]
    assert proc.returncode == Exit.REJECTED or discovery_lag_alarm_only(proc), said
    at = re.search(r"two hosts: link down at step (\d+)", proc.stdout)
    assert at and 5 <= int(at.group(1)) < 9, said
    assert "link up again" not in proc.stdout and "killed host" not in proc.stdout, said
    down = re.search(r"fault not completed: --link-down 5:600: the link was still down when the run ended at "
                     r"step (\d+), [\d.]+ s into its 600 s", proc.stderr)
    assert down and int(at.group(1)) <= int(down.group(1)) <= 9, said
    assert re.search(r"fault not completed: --kill-side b:600s: host B \(estimator, controller\) never killed: "
                     r"the run ended at step \d+, before 600 s after step 0", proc.stderr), said
    unfinished = kpis["verdict"]["unfinished_faults"]
    assert len(unfinished) == 2 and unfinished[0].startswith("--link-down 5:600: "), unfinished
    assert any(r.startswith("2 fault(s) asked for did not happen in full: --link-down 5:600: ")
               for r in kpis["verdict"]["reasons"]), kpis["verdict"]
    assert kpis["applied_hold_steps"] >= 1                  # the plant held through the outage
    left = [ns for ns in two_hosts.list_namespaces() if ns.split("-")[1] == str(os.getpid())]
    assert not left, left


@needs_root
@pytest.mark.slow
def test_full_case_study_1_across_two_hosts_equals_one_host(tmp_path, ros_domain):
    one, two = str(tmp_path / "one"), str(tmp_path / "two")
    sfc_run(one, ros_domain, steps=150, switch=35)
    sfc_run(two, ros_domain, "--two-hosts", steps=150, switch=35)
    assert series(two, "/sfc/plant/applied_setpoint", APPLIED) == series(one, "/sfc/plant/applied_setpoint", APPLIED)


@needs_root
@pytest.mark.slow
def test_link_down_20s_holds_then_resumes_and_loses_nothing(tmp_path, ros_domain):
    """The link down for 20 s mid-run: the plant holds (misses counted, the steps marked held),
    the loop resumes once the link is back (the MPC commands again, no fallback applied), and the
    bag misses nothing: every step's outlet, NARX state and applied setpoint, a controller
    setpoint for every step but the held ones (the 30 s participant lease of the profile keeps
    both sides matched, so what was sent meanwhile arrives afterwards). The outage is scheduled at
    the plant's step 5, so it happens in full however fast the machine solves (in wall seconds
    after step 0, 60 quick steps once ended before the link came back); the run says it did.

    Seen since the outage completes: the MPC may answer the state of the outage's last held step,
    which crosses the link when it is back, with a fallback (the estimator marks that state
    invalid: "applied inputs (or feed) unknown for steps <the held step before>"); the plant has
    moved on and refuses it as stale. The KPIs count it (every answer after the warm-up does), so
    the test asserts that every fallback answers a held step, never one the plant applied."""
    out = str(tmp_path / "down")
    proc, kpis = sfc_run(out, ros_domain, "--two-hosts", "--link-down", "5:20", "--allow-holds", steps=60,
                         switch=35)
    down = re.search(r"two hosts: link down at step (\d+)", proc.stdout)
    assert down and int(down.group(1)) >= 5 and "link up again at step" in proc.stdout, proc.stdout[-2000:]
    assert kpis["verdict"]["accepted"] is True and kpis["verdict"]["unfinished_faults"] == [], kpis["verdict"]
    assert kpis["complete"] is True and kpis["missing"] == {}, kpis
    applied = series(out, "/sfc/plant/applied_setpoint", APPLIED)
    held = [r[0] for r in applied if r[-1]]
    assert held and held[0] >= int(down.group(1)), (held, down.group(0))
    misses = int(node_logs(out)["plant.log"].split("(misses ")[1].split(",")[0])
    assert held and len(held) == misses == kpis["applied_hold_steps"], (held, misses)
    assert held == list(range(held[0], held[0] + len(held))), "the held steps are the outage's, in a row"
    after = [r for r in applied if r[0] > held[-1]]
    assert after and all(r[4] == "mpc" and not r[-1] for r in after), "the loop resumed"
    diagnostics = series(out, "/sfc/mpc/diagnostics", ("step", "fallback"))
    warmup = load_scenario("case_study_1").warmup_steps           # answers the KPIs do not count
    fallbacks = [k for k, fallback in diagnostics if fallback and k >= warmup]
    assert len(fallbacks) == kpis["fallbacks"] and set(fallbacks) <= set(held), (fallbacks, held)
    steps = [s for (s,) in series(out, "/sfc/estimator/narx_state", ("step",))]
    assert {r[0] for r in applied} <= set(steps), "a NARX state for every step, held ones included"


@needs_root
@pytest.mark.slow
def test_host_b_killed_the_plant_says_so_and_ends_with_exit_4(tmp_path, ros_domain):
    """Host B's processes (estimator, MPC) SIGKILLed at the plant's step 5: the plant holds, then, its controller
    gone from /sfc/setpoint for controller_lost_timeout_s after the DDS lease, says so and ends
    with exit code 4; sfc run says the same and ends with 5; the recorder's bag is finalised."""
    out = str(tmp_path / "kill_b")
    proc, _ = sfc_run(out, ros_domain, "--two-hosts", "--kill-side", "b:5", "--allow-holds", steps=150,
                      switch=35, check=False)
    assert proc.returncode == 5, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert re.search(r"killed host B \(estimator, controller\) at step \d+", proc.stdout), proc.stdout[-2000:]
    assert "controller 'sfc_mpc_node' lost" in proc.stderr and "exit code 4" in proc.stderr
    from sfc_bags.reader import open_bag

    applied = series(out, "/sfc/plant/applied_setpoint", APPLIED)
    assert applied and applied[-1][-1] is True                        # the last steps held
    assert open_bag(out).message_count > 0


@needs_root
@pytest.mark.slow
def test_host_a_killed_host_b_sees_the_plant_leave(ros_domain):
    """Host A's processes (the plant) SIGKILLed: host B's graph loses the plant once its DDS
    lease runs out; the estimator and the responder keep waiting and stop cleanly (exit 0)."""
    import threading

    from sfc_bench.graph import PLANT_COMMON

    from sfc_ros.launcher import Graph

    logs = tempfile.mkdtemp(prefix="sfc-two-hosts-kill-a-")
    with two_hosts.TwoHosts() as hosts, Graph(ros_domain, logs) as graph:
        graph.start("estimator", "sfc_estimator", "estimator_node", {"use_sim_time": True},
                    params_files=[str(bringup_file("config", "estimator.yaml"))], **hosts.placement("estimator"))
        graph.start("responder", "sfc_testing", "responder",
                    {"trigger": "narx_state", "source": "mpc", "use_sim_time": True}, **hosts.placement("responder"))
        plant = graph.start("plant", "sfc_plant", "plant_node",
                            dict(PLANT_COMMON, max_steps=0, mode="lockstep", lockstep_timeout_s=2.0,
                                 startup_timeout_s=120.0),
                            params_files=[str(bringup_file("config", "plant.yaml"))], **hosts.placement("plant"))
        seen = {}
        probe = threading.Thread(target=lambda: seen.update(
            gone_s=hosts.wait_node_gone(ros_domain, "sfc_plant", timeout_s=240.0)))
        probe.start()
        deadline = time.monotonic() + 120
        while "plant ready" not in plant.output() and time.monotonic() < deadline:
            time.sleep(0.5)
        time.sleep(8.0)                       # stepping, and seen from host B
        assert plant.alive() and not seen, plant.tail()
        killed = hosts.kill_side("a")
        t_kill = time.monotonic()
        probe.join(timeout=300)
        assert plant.pid in killed and plant.wait(timeout=10) == -9
        assert "gone_s" in seen, "host B never saw the plant leave"
        lease = time.monotonic() - t_kill
        codes = graph.stop()
    assert 0 < lease < 120
    assert codes["estimator"] == 0 and codes["responder"] == 0, codes
