"""Two hosts: the plant and the recorder in one network namespace, the estimator and the MPC in
another, a veth pair between them, DDS over UDP only (sfc_cli.two_hosts, `sfc run --two-hosts`).

Case study 1 across the link gives the applied setpoints of one host, bit for bit, without loss and
at 30 % packet loss both ways (the shipped Fast DDS profile: no missed step); the namespaces, the
veth pair and the loss rules are gone at the end, also when the body fails. Needs root (CI runs as
root); elsewhere every test here skips and says why. The figures (steps per 10 s with and without
loss, the outage's held steps) are benchmarks: sfc_cli/bench_two_hosts.py.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

import pytest
from conftest import ROOT
from support.nodes import scenario_file

from sfc_cli import two_hosts
from sfc_contract.paths import bringup_file

SFC = os.path.join(ROOT, "bin", "sfc")
WHY = two_hosts.unavailable()
pytestmark = pytest.mark.skipif(bool(WHY), reason=f"two hosts: {WHY}")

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


@pytest.mark.parametrize("discovery", two_hosts.DISCOVERY)
def test_lockstep_loop_across_the_link_each_node_in_its_namespace(ros_domain, discovery):
    """plant (A) -> estimator, responder (B) -> plant: every step answered across the veth, each
    process in its side's namespace with UDPv4 only and the shipped profile read without error;
    discovery by multicast on the subnet or by static unicast peers. The UDP ports the nodes bind
    are those of the RTPS port formula (docs/deployment.md)."""
    from sfc_cli.bench_graph import PLANT_COMMON, _plant_report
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
            environ = open(f"/proc/{node.pid}/environ", "rb").read().split(b"\0")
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
    assert proc.returncode != 0 and "--two-hosts" in proc.stderr
    proc = subprocess.run([SFC, "run", "--two-hosts", "--link-down", "soon", "--out", str(tmp_path / "y")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "AT_S:DURATION_S" in proc.stderr


@pytest.mark.slow
def test_full_case_study_1_across_two_hosts_equals_one_host(tmp_path, ros_domain):
    one, two = str(tmp_path / "one"), str(tmp_path / "two")
    sfc_run(one, ros_domain, steps=150, switch=35)
    sfc_run(two, ros_domain, "--two-hosts", steps=150, switch=35)
    assert series(two, "/sfc/plant/applied_setpoint", APPLIED) == series(one, "/sfc/plant/applied_setpoint", APPLIED)


@pytest.mark.slow
def test_link_down_20s_holds_then_resumes_and_loses_nothing(tmp_path, ros_domain):
    """The link down for 20 s mid-run: the plant holds (misses counted, the steps marked held),
    the loop resumes once the link is back (the MPC commands again, no fallback), and the bag
    misses nothing: every step's outlet, NARX state and applied setpoint, a controller setpoint
    for every step but the held ones (the 30 s participant lease of the profile keeps both
    sides matched, so what was sent meanwhile arrives afterwards)."""
    out = str(tmp_path / "down")
    proc, kpis = sfc_run(out, ros_domain, "--two-hosts", "--link-down", "5:20", "--allow-holds", steps=60,
                         switch=35)
    assert "link down at" in proc.stdout and "link up again at" in proc.stdout
    assert kpis["complete"] is True and kpis["missing"] == {}, kpis
    applied = series(out, "/sfc/plant/applied_setpoint", APPLIED)
    held = [r[0] for r in applied if r[-1]]
    misses = int(node_logs(out)["plant.log"].split("(misses ")[1].split(",")[0])
    assert held and len(held) == misses == kpis["applied_hold_steps"], (held, misses)
    assert held == list(range(held[0], held[0] + len(held))), "the held steps are the outage's, in a row"
    after = [r for r in applied if r[0] > held[-1]]
    assert after and all(r[4] == "mpc" and not r[-1] for r in after), "the loop resumed"
    assert kpis["fallbacks"] == 0
    steps = [s for (s,) in series(out, "/sfc/estimator/narx_state", ("step",))]
    assert {r[0] for r in applied} <= set(steps), "a NARX state for every step, held ones included"


@pytest.mark.slow
def test_host_b_killed_the_plant_says_so_and_ends_with_exit_4(tmp_path, ros_domain):
    """Host B's processes (estimator, MPC) SIGKILLed mid-run: the plant holds, then, its controller
    gone from /sfc/setpoint for controller_lost_timeout_s after the DDS lease, says so and ends
    with exit code 4; sfc run says the same and ends with 5; the recorder's bag is finalised."""
    out = str(tmp_path / "kill_b")
    proc, _ = sfc_run(out, ros_domain, "--two-hosts", "--kill-side", "b:5", "--allow-holds", steps=150,
                      switch=35, check=False)
    assert proc.returncode == 5, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "killed host B" in proc.stdout
    assert "controller 'sfc_mpc_node' lost" in proc.stderr and "exit code 4" in proc.stderr
    from sfc_bags.reader import open_bag

    applied = series(out, "/sfc/plant/applied_setpoint", APPLIED)
    assert applied and applied[-1][-1] is True                        # the last steps held
    assert open_bag(out).message_count > 0


@pytest.mark.slow
def test_host_a_killed_host_b_sees_the_plant_leave(ros_domain):
    """Host A's processes (the plant) SIGKILLed: host B's graph loses the plant once its DDS
    lease runs out; the estimator and the responder keep waiting and stop cleanly (exit 0)."""
    import threading

    from sfc_cli.bench_graph import PLANT_COMMON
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
