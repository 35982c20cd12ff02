"""Two hosts on one machine: the plant side and the controller side in two network namespaces.

``sfc run --two-hosts`` (and the tests and benchmarks) put the plant and the recorder (and the live
bridge) in one network namespace, "host A", and the estimator and the controller in another, "host
B", joined by a veth pair with an address at each end (``10.231.0.1/24`` on A, ``10.231.0.2/24`` on
B). Nothing else is in them: no route leaves them, so the traffic of the graph stays on the veth
pair. DDS runs over UDP only (``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``: no shared memory between the
two sides, which the namespaces would otherwise share through /dev/shm) and discovers across the
link (``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``: SPDP multicast on the veth). The nodes are started
through ``ip netns exec NS`` (:meth:`sfc_ros.launcher.Graph.start`'s ``prefix``), which execs
them in their own process, so that signals and exit codes are the node's.

Faults across the link (:class:`TwoHosts`): the link down and up again (both ends of the veth),
packet loss both ways (an nftables ``numgen random`` drop rule on each side's output to the veth,
or iptables' ``statistic`` match where nft is missing; the kernel has no netem), and killing one
side's processes (the test and the benchmark do it through the graph's processes). ``sfc run
--two-hosts``'s options, and its faults scheduled at the plant's steps: :mod:`sfc_cli.two_hosts_run`.

It needs root (CAP_NET_ADMIN): :func:`unavailable` says why not, else ''. Every namespace is named
``sfc2h-<pid>-<random>-{a,b}``; :meth:`TwoHosts.close` deletes both (the veth pair goes with them),
also after an exception, and :func:`sweep_stale` deletes those whose creating process is gone.

The Fast DDS XML profile ``sfc_bringup/config/fastdds_two_hosts.xml`` (reliable writers' heartbeat
period and the readers' / writers' response delays, docs/deployment.md) is passed to both sides
with ``FASTDDS_DEFAULT_PROFILES_FILE`` unless told otherwise (``profile=""``: Fast DDS's defaults).
"""
from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import subprocess
import sys
import time
from typing import Mapping, Optional, Sequence

from sfc_contract import paths

NS_PREFIX = "sfc2h-"
#: the address of each side on the veth pair (a /24 of their own; nothing else is on it)
ADDRESSES = {"a": "10.231.0.1", "b": "10.231.0.2"}
PREFIX_LEN = 24
#: which side each role of the graph runs on
HOST_OF_ROLE = {"plant": "a", "recorder": "a", "bridge": "a",
                "estimator": "b", "mpc": "b", "open_loop": "b", "controller": "b", "responder": "b"}
#: the Fast DDS profile shipped for the link (FASTDDS_DEFAULT_PROFILES_FILE on both sides)
PROFILE_FILE = "fastdds_two_hosts.xml"
#: how the two sides find each other (TwoHosts(discovery=...), sfc run --discovery)
DISCOVERY = ("subnet", "static")
SIDE_NAMES = {"a": "host A (plant, recorder)", "b": "host B (estimator, controller)"}


#: the RTPS well-known port formula (the DDS interoperability standard, Fast DDS's defaults):
#: port base PB, domain gain DG, participant gain PG, offsets d0 .. d3
PB, DG, PG, D0, D1, D2, D3 = 7400, 250, 2, 0, 10, 1, 11


def rtps_ports(domain_id: int, participants: int) -> dict:
    """The UDP ports a DDS domain uses on a host with ``participants`` participants (each ROS 2
    node process is one; the i-th one on a host takes participant id i): discovery multicast
    (SPDP, every host), user multicast, and per participant its discovery (metatraffic) and user
    unicast ports. What a firewall between the hosts must let in (docs/deployment.md)."""
    if not 0 <= int(domain_id) <= 232:
        raise ValueError(f"ROS_DOMAIN_ID {domain_id} outside 0..232")
    base = PB + DG * int(domain_id)
    return {"discovery_multicast": base + D0, "user_multicast": base + D2,
            "discovery_unicast": [base + D1 + PG * i for i in range(int(participants))],
            "user_unicast": [base + D3 + PG * i for i in range(int(participants))]}


def default_profile() -> str:
    return str(paths.bringup_file("config", PROFILE_FILE))


def unavailable() -> str:
    """Why two network namespaces cannot be made here ('' when they can)."""
    if os.geteuid() != 0:
        return "needs root (network namespaces and a veth pair: CAP_NET_ADMIN)"
    if shutil.which("ip") is None:
        return "needs the 'ip' command (iproute2)"
    return ""


def loss_tool() -> str:
    """'nft', 'iptables' or '' (no way to drop packets at random)."""
    for tool in ("nft", "iptables"):
        if shutil.which(tool):
            return tool
    return ""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if check and proc.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {proc.stderr.strip() or proc.returncode}")
    return proc


def list_namespaces() -> list:
    proc = _ip("netns", "list", check=False)
    return [line.split()[0] for line in proc.stdout.splitlines() if line.strip()]


def sweep_stale() -> list:
    """Delete the sfc2h-* namespaces whose creating process (the pid in the name) is gone; their
    names. Nodes still running in one keep it alive until they exit, unreachable."""
    gone = []
    for ns in list_namespaces():
        m = re.match(re.escape(NS_PREFIX) + r"(\d+)-", ns)
        if m and not os.path.exists(f"/proc/{m.group(1)}"):
            _ip("netns", "delete", ns, check=False)
            gone.append(ns)
    return gone


class TwoHosts:
    """Two network namespaces joined by a veth pair (see the module docstring); a context manager.

    ``profile``: the Fast DDS XML profile file both sides load (None: the shipped one, '': none).
    ``discovery``: "subnet" (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, multicast announcements on the
    link) or "static" (LOCALHOST and ROS_STATIC_PEERS = the other side's address: unicast only).
    """

    def __init__(self, profile: Optional[str] = None, discovery: str = "subnet"):
        why = unavailable()
        if why:
            raise RuntimeError(f"two hosts: {why}")
        sweep_stale()
        tag = f"{os.getpid()}-{secrets.token_hex(3)}"
        self.ns = {side: f"{NS_PREFIX}{tag}-{side}" for side in "ab"}
        short = tag.split("-")[1]
        self.dev = {side: f"s2h{short}{side}" for side in "ab"}   # interface names: <= 15 chars
        if discovery not in DISCOVERY:
            raise ValueError(f"discovery {discovery!r}: one of {', '.join(DISCOVERY)}")
        self.discovery = discovery
        self.profile = default_profile() if profile is None else profile
        self.loss_pct = 0.0
        self.link_is_up = False
        self.log: list = []          # (monotonic time, what) of every fault applied
        self._remote_seen: set = set()
        self._made: list = []
        try:
            self._create()
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ plumbing
    def _create(self) -> None:
        for side in "ab":
            _ip("netns", "add", self.ns[side])
            self._made.append(self.ns[side])
        _ip("link", "add", "name", self.dev["a"], "netns", self.ns["a"], "type", "veth",
            "peer", "name", self.dev["b"], "netns", self.ns["b"])
        for side in "ab":
            _ip("-n", self.ns[side], "addr", "add", f"{ADDRESSES[side]}/{PREFIX_LEN}", "dev", self.dev[side])
            _ip("-n", self.ns[side], "link", "set", "lo", "up")
        self.link(True)

    def link(self, up: bool) -> None:
        """Both ends of the veth up or down. Down, each side's sends to the other fail (no route)
        and nothing arrives; up again, the routes (the subnet's and the multicast one that
        SUBNET discovery sends its announcements on) come back."""
        for side in "ab":
            _ip("-n", self.ns[side], "link", "set", self.dev[side], "up" if up else "down")
        if up:
            for side in "ab":
                _ip("-n", self.ns[side], "route", "replace", "224.0.0.0/4", "dev", self.dev[side])
        self.link_is_up = up
        self.log.append((time.monotonic(), "link up" if up else "link down"))

    def set_loss(self, pct: float) -> None:
        """Drop ``pct`` % of the packets each side sends to the other (both ways), at random per
        packet; 0 removes the rules."""
        pct = float(pct)
        if not 0.0 <= pct < 100.0:
            raise ValueError(f"packet loss {pct} % outside 0 .. 100")
        tool = loss_tool()
        if not tool:
            raise RuntimeError("packet loss needs nftables or iptables (apt-get install nftables)")
        for side in "ab":
            self._clear_loss(side, tool)
            if pct > 0:
                self._add_loss(side, tool, pct)
        self.loss_pct = pct
        self.log.append((time.monotonic(), f"loss {pct:g} %"))

    def _run_in(self, side: str, cmd: Sequence[str], input_text: Optional[str] = None,
                check: bool = True) -> subprocess.CompletedProcess:
        proc = subprocess.run(["ip", "netns", "exec", self.ns[side], *cmd], input=input_text,
                              capture_output=True, text=True, timeout=30)
        if check and proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} in {self.ns[side]}: {proc.stderr.strip()}")
        return proc

    def _add_loss(self, side: str, tool: str, pct: float) -> None:
        dev = self.dev[side]
        if tool == "nft":
            # numgen random mod 10000 < pct*100: pct with two decimals
            rules = ("table inet sfc_loss {\n chain out {\n  type filter hook output priority 0; policy accept;\n"
                     f'  oifname "{dev}" numgen random mod 10000 < {int(round(pct * 100))} drop\n }}\n}}\n')
            self._run_in(side, ["nft", "-f", "-"], input_text=rules)
        else:
            self._run_in(side, ["iptables", "-A", "OUTPUT", "-o", dev, "-m", "statistic", "--mode", "random",
                                "--probability", f"{pct / 100.0:.4f}", "-j", "DROP"])

    def _clear_loss(self, side: str, tool: str) -> None:
        if tool == "nft":
            self._run_in(side, ["nft", "delete", "table", "inet", "sfc_loss"], check=False)
        else:
            self._run_in(side, ["iptables", "-F", "OUTPUT"], check=False)

    def close(self) -> None:
        """Delete both namespaces (and with them the veth pair and the loss rules)."""
        for ns in self._made:
            _ip("netns", "delete", ns, check=False)
        self._made = []

    def __enter__(self) -> "TwoHosts":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ what the nodes get
    def side_of(self, role: str) -> str:
        try:
            return HOST_OF_ROLE[role]
        except KeyError:
            raise KeyError(f"two hosts: no side for the role {role!r}") from None

    def env(self, side: str) -> dict:
        env = {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
        if self.discovery == "static":
            env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                       ROS_STATIC_PEERS=ADDRESSES["b" if side == "a" else "a"])
        else:
            env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
        if self.profile:   # Fast DDS 2.x (Jazzy) reads the first, 3.x the second
            env["FASTRTPS_DEFAULT_PROFILES_FILE"] = env["FASTDDS_DEFAULT_PROFILES_FILE"] = self.profile
        return env

    def remote(self, node) -> bool:
        """A node (a launcher NodeProcess named by its role) of host B: ``sfc run`` runs on host A
        and leaves it to the plant to notice that one is gone (its controller_lost_timeout_s)."""
        if node.name not in self._remote_seen and self.side_of(node.name) == "b":
            self._remote_seen.add(node.name)
            print(f"  two hosts: host B's {node.name} exited ({node.popen.returncode}); the plant on host A "
                  "holds its setpoint until its controller is back or controller_lost_timeout_s", flush=True)
        return self.side_of(node.name) == "b"

    def placement(self, role: str) -> dict:
        """Keyword arguments of :meth:`sfc_ros.launcher.Graph.start` that run ``role`` on its side."""
        side = self.side_of(role)
        return {"prefix": ["ip", "netns", "exec", self.ns[side]], "env": self.env(side)}

    def _probe(self, side: str, function: str, arguments: dict, timeout_s: float):
        """``sfc_cli.two_hosts.<function>(**arguments)`` in a probe process inside one side's
        namespace (its DDS environment); its JSON result. TimeoutError when it timed out."""
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p and os.path.isdir(p)),
                   **self.env(side))
        env.pop("ROS_LOCALHOST_ONLY", None)
        code = ("import json, os, sys\nfrom sfc_cli import two_hosts\n"
                "two_hosts.PROBE_RANGE = os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']\n"
                "try:\n print(json.dumps(getattr(two_hosts, sys.argv[1])(**json.loads(sys.argv[2]))))\n"
                "except TimeoutError as exc:\n print(exc, file=sys.stderr); sys.exit(3)\n")
        proc = subprocess.run(["ip", "netns", "exec", self.ns[side], sys.executable, "-c", code, function,
                               json.dumps(arguments)], env=env, capture_output=True, text=True,
                              timeout=timeout_s + 60)
        if proc.returncode == 3:
            raise TimeoutError(f"{SIDE_NAMES[side]}: {proc.stderr.strip()}")
        if proc.returncode != 0:
            raise RuntimeError(f"{SIDE_NAMES[side]}: the DDS probe failed: {proc.stderr.strip()[-1000:]}")
        return json.loads(proc.stdout.strip().splitlines()[-1])

    def wait_for_subscribers(self, domain_id: int, wanted: Mapping[str, int], timeout_s: float,
                             side: str = "b") -> dict:
        """:func:`sfc_ros.launcher.wait_for_subscribers` from inside one side (a probe process in
        its namespace, discovering across the link)."""
        return self._probe(side, "_probe_subscribers", {"domain": int(domain_id), "wanted": dict(wanted),
                                                         "timeout": float(timeout_s)}, timeout_s)

    def wait_node_gone(self, domain_id: int, node: str, timeout_s: float, side: str = "b") -> float:
        """What one side sees of the other's death: wall seconds until ``node`` (seen first) is no
        longer in this side's ROS graph (its participant's DDS lease ran out)."""
        return self._probe(side, "_probe_node_gone", {"domain": int(domain_id), "node": node,
                                                       "timeout": float(timeout_s)}, timeout_s)

    def kill_side(self, side: str) -> list:
        """SIGKILL every process in one side's namespace (the host dies); their pids."""
        proc = _ip("netns", "pids", self.ns[side], check=False)
        pids = [int(p) for p in proc.stdout.split()]
        for pid in pids:
            try:
                os.kill(pid, 9)
            except ProcessLookupError:
                pass
        self.log.append((time.monotonic(), f"killed {SIDE_NAMES[side]}: {len(pids)} processes"))
        return pids


#: the discovery range of a probe process (its side's; set by TwoHosts._probe)
PROBE_RANGE = "SUBNET"


def _probe_subscribers(domain: int, wanted: dict, timeout: float) -> dict:
    from sfc_ros.launcher import wait_for_subscribers

    return wait_for_subscribers(domain, wanted, timeout, discovery_range=PROBE_RANGE)


def _probe_node_gone(domain: int, node: str, timeout: float) -> float:
    """In a probe process: wait until ``node`` is in the graph, then until it is gone; the wall
    seconds from the start of the probe until it was gone."""
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    t0 = time.monotonic()
    context = Context()
    rclpy.init(context=context, domain_id=int(domain), signal_handler_options=SignalHandlerOptions.NO)
    probe = rclpy.create_node("sfc_two_hosts_probe", context=context)
    try:
        seen = False
        while time.monotonic() - t0 < timeout:
            present = node in probe.get_node_names()
            seen = seen or present
            if seen and not present:
                return time.monotonic() - t0
            time.sleep(0.2)
        raise TimeoutError(f"{node} {'still in' if seen else 'never in'} the graph after {timeout:g} s")
    finally:
        probe.destroy_node()
        rclpy.shutdown(context=context)
