"""The lockstep loop under a flood of other publishers' setpoints (the plant's command authority).

Graph as ``sfc_bench.graph``'s ``lockstep_steps_per_10s`` (plant in lockstep from a steady state +
estimator + the instant responder answering every NARX state), but with the command authority on:
a fresh key, the responder signs, the plant accepts only it. Then the same with sfc_testing's
``rogue_publisher`` flooding /sfc/setpoint at 5000 msg/s from a separate process, answering the
very step the plant waits for with valid flows and a faked source / controller_id (no key).

``lockstep_signed_steps_per_10s``  without the flood (authority on)
``flood_lockstep_steps_per_10s``   with the 5000 msg/s rogue (target: at least half of the above)
``flood_lockstep_ratio``           the two as a ratio (median of the repeats, interleaved)
``flood_invalid_lockstep_steps_per_10s``  with 4800 msg/s of NaN and 100 kB-source setpoints
``flood_rogue_msgs_per_s``         what the rogue achieved; ``flood_misses`` lockstep misses under
                                   the floods (0 expected: no authorized answer lost)
``lockstep_signed_all_steps_per_10s``  every loop message signed and verified (docs/authority.md,
                                   "The controller's inputs"): the plant signs outlet / feed /
                                   applied setpoint, the estimator verifies them and signs its state,
                                   the responder verifies the state (as the MPC does) and signs its
                                   answer; interleaved with ``lockstep_signed_steps_per_10s``
``flood_inputs_lockstep_steps_per_10s`` / ``flood_inputs_lockstep_ratio``  the same, all signed,
                                   under 5000 msg/s of forged samples in total: a rogue at 2500 msg/s
                                   of outlet samples of the next step with 0.3 x the sizes and one at
                                   2500 msg/s of NARX states with 0.6 x the history (target >= 0.5 of
                                   the all-signed rate)
``flood_inputs_lockstep_ratio_shared_cpus``  the same flood with the rogues on the loop's own cores
                                   (below; the figure of the earlier rounds)
``flood_inputs_rogue_cpu`` / ``flood_inputs_consumers_cpu``  cores the two rogues / the estimator and
                                   the responder used in the flooded runs (1.0 = one core)
``loop_auth_sign_us`` / ``loop_auth_verify_us``  per message (an outlet sample and a NARX state of lag
                                   4, the mean of the two; in-process, 4000 each)

Where the attacker runs (``measure(attacker=...)``). An attacker "on the domain" is another host: its
samples cost the loop what receiving and refusing them costs, not the attacker's own CPU. On one
machine that is emulated with ``attacker="remote"`` (the input-flood figures), as ``sfc run
--two-hosts`` does (sfc_cli.two_hosts): the loop's nodes run in one network namespace, pinned to
the machine's CPUs but the last (``taskset``), the rogues in the other, pinned to the last CPU, their
DDS over UDP only; so the forged samples reach the loop as datagrams over the veth link, as from
another host, and the rogues' own work does not take the loop's cores. The clean run of the ratio
(``lockstep_signed_all_pinned_steps_per_10s``) places the loop in the same way. ``attacker="local"``
(the setpoint-flood figures and ``flood_inputs_lockstep_ratio_shared_cpus``): the rogues share the
loop's cores and shared memory, a local process that also takes CPU from the loop -- which no
message authentication can give back. Where "remote" cannot be emulated (not root, fewer than two
CPUs, no ``taskset``) its figures are left out and the reason is printed.

The plant reports its throughput (steps per 10 s of wall time from step 0 to max_steps) in its log.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import statistics
import tempfile
import threading
import time

from sfc_bench.graph import PLANT_COMMON, _domain, _plant_report
from sfc_cli import two_hosts
from sfc_contract.authority import create_key_file
from sfc_contract.graph import plant_startup_gate
from sfc_contract.loop_auth import provision_keyrings
from sfc_contract.paths import bringup_file
from sfc_ros.launcher import Graph, release_domain

ROGUE_RATE_HZ = 5000.0
INVALID_RATE_HZ = 4800.0
_TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def remote_placement() -> tuple[list, list]:
    """(the loop's CPUs, the attacker's CPUs) for ``attacker="remote"``: the last CPU this process may
    run on for the rogues, the others for the loop. RuntimeError saying why when it cannot be done."""
    why = two_hosts.unavailable()
    if why:
        raise RuntimeError(f"two network namespaces: {why}")
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if len(cpus) < 2:
        raise RuntimeError(f"an attacker on its own CPU needs 2 CPUs, this process may use "
                           f"{len(cpus) or 'an unknown number'}")
    if shutil.which("taskset") is None:
        raise RuntimeError("no taskset (util-linux) to pin the processes to CPUs")
    return cpus[:-1], cpus[-1:]


def _pinned(cpus) -> list:
    return ["taskset", "-c", ",".join(str(c) for c in cpus)]


def _cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` so far (Linux /proc), None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _TICKS
    except (OSError, IndexError, ValueError):
        return None


def _placement(pid: int) -> dict:
    """Where process ``pid`` runs: the CPUs it may use and its network namespace (Linux /proc)."""
    try:
        return {"cpus": sorted(os.sched_getaffinity(pid)), "netns": os.readlink(f"/proc/{pid}/ns/net")}
    except OSError:
        return {}


class CpuSampler:
    """The CPU each node process used while the plant ran: /proc/<pid>/stat read every 0.1 s in a
    thread; :meth:`shares` gives CPU seconds per wall second (1.0 = one core) per node name, from the
    first sample to the last one taken while every process was alive."""

    def __init__(self, nodes, period_s: float = 0.1):
        self.nodes, self.period_s = list(nodes), period_s
        self.placement: dict = {}       # node name -> {"cpus": [...], "netns": "net:[...]"}, at the first sample
        self.first: dict = {}
        self.last: dict = {}
        self.t_first = self.t_last = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            got = {n.name: _cpu_s(n.pid) for n in self.nodes}
            if any(v is None for v in got.values()):
                if self.t_first is not None:
                    return              # one has exited (the plant at max_steps): keep the last full set
            elif self.t_first is None:
                self.first, self.t_first = got, now
                self.placement = {n.name: _placement(n.pid) for n in self.nodes}
            else:
                self.last, self.t_last = got, now
            self._stop.wait(self.period_s)

    def shares(self) -> dict:
        if self.t_first is None or self.t_last is None or self.t_last <= self.t_first:
            return {}
        dt = self.t_last - self.t_first
        return {k: round((self.last[k] - self.first[k]) / dt, 3) for k in self.first}


def measure(n_steps: int, rogue: str | None = None, rate_hz: float = ROGUE_RATE_HZ,
            domain_id: int | None = None, timeout_s: float = 180.0, signed_all: bool = False,
            input_flood: bool = False, rogue_nice: int = 0, lockstep_timeout_s: float = 2.0,
            attacker: str = "local") -> dict:
    """The signed lockstep loop for n_steps, with a rogue of ``rogue`` kind (valid | mixed) or none;
    ``signed_all``: every loop message signed and verified (key rings); ``input_flood``: (all signed)
    two rogues forging outlet and state samples at rate_hz / 2 each; ``lockstep_timeout_s``: how long
    the plant waits for a step's answer before it holds (a miss); ``attacker``: "local" (the rogues
    share the loop's cores and shared memory) or "remote" (module docstring: the loop pinned to its
    CPUs, also without a rogue, the rogues to their own, over UDP). Steps, wall_s, steps_per_10s,
    misses, refused, the rogues' reports, logs, cpu (cores per node), attacker."""
    if attacker not in ("local", "remote"):
        raise ValueError(f"attacker {attacker!r}: 'local' or 'remote'")
    hosts = None
    loop_at, rogue_at, loop_env, rogue_env = [], [], None, None
    if attacker == "remote":
        loop_cpus, rogue_cpus = remote_placement()
        hosts = two_hosts.TwoHosts(profile="")          # Fast DDS's defaults, as in the local runs
        loop_at = ["ip", "netns", "exec", hosts.ns["a"], *_pinned(loop_cpus)]
        rogue_at = ["ip", "netns", "exec", hosts.ns["b"], *_pinned(rogue_cpus)]
        # the loop's nodes keep shared memory among themselves (one host); the rogues have UDP only
        loop_env, rogue_env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, hosts.env("b")
    try:
        return _measure(n_steps, rogue, rate_hz, domain_id, timeout_s, signed_all, input_flood, rogue_nice,
                        lockstep_timeout_s, attacker, loop_at, rogue_at, loop_env, rogue_env)
    finally:
        if hosts is not None:
            hosts.close()


def _measure(n_steps, rogue, rate_hz, domain_id, timeout_s, signed_all, input_flood, rogue_nice,
             lockstep_timeout_s, attacker, loop_at, rogue_at, loop_env, rogue_env) -> dict:
    domain, allocated = _domain(domain_id)
    logs = tempfile.mkdtemp(prefix="sfc-bench-authority-")
    key = create_key_file(os.path.join(logs, "authority.key"))
    signed_all = signed_all or input_flood
    rings = provision_keyrings(logs) if signed_all else {}
    report: dict = {}
    try:
        with Graph(domain, logs) as graph:
            graph.start("estimator", "sfc_estimator", "estimator_node",
                        {"use_sim_time": True, "authority_keyring_file": rings.get("estimator", "")},
                        params_files=[str(bringup_file("config", "estimator.yaml"))], prefix=loop_at, env=loop_env)
            graph.start("responder", "sfc_testing", "responder",
                        {"trigger": "narx_state", "source": "mpc", "use_sim_time": True,
                         "authority_key_file": key, "authority_keyring_file": rings.get("mpc", "")},
                        prefix=loop_at, env=loop_env)
            floods = []
            if rogue:
                floods.append(graph.start("rogue", "sfc_testing", "rogue_publisher", prefix=rogue_at, env=rogue_env,
                                          args=["--rate-hz", str(rate_hz), "--duration-s", str(timeout_s),
                                                "--kind", rogue, "--controller-id", "sfc_responder"]))
            if input_flood:
                half = str(rate_hz / 2)
                nice = rogue_at + (["nice", "-n", str(rogue_nice)] if rogue_nice else [])
                at = {"prefix": nice, "env": rogue_env}
                floods.append(graph.start("rogue_outlet", "sfc_testing", "rogue_publisher", **at, args=[
                    "--topic", "outlet", "--kind", "scaled", "--scale", "0.3", "--step-offset", "1",
                    "--rate-hz", half, "--duration-s", str(timeout_s), "--node-name", "sfc_rogue_outlet"]))
                floods.append(graph.start("rogue_state", "sfc_testing", "rogue_publisher", **at, args=[
                    "--topic", "narx_state", "--kind", "scaled", "--scale", "0.6",
                    "--rate-hz", half, "--duration-s", str(timeout_s), "--node-name", "sfc_rogue_state"]))
            # step 0 once the estimator and the rogues that copy the outlet (the setpoint rogue, the
            # outlet forger) are subscribed to it by name: a count is met by a rogue before the
            # estimator (its first outlet lost, step 0 missed), and the flood is on from step 0
            gate = plant_startup_gate([])
            followers = (["sfc_rogue"] if rogue else []) + (["sfc_rogue_outlet"] if input_flood else [])
            gate["startup_outlet_subscriber_nodes"] = ",".join([gate["startup_outlet_subscriber_nodes"], *followers])
            gate["startup_min_outlet_subscribers"] += len(followers)
            plant = graph.start("plant", "sfc_plant", "plant_node",
                                dict(PLANT_COMMON, **gate, max_steps=int(n_steps), mode="lockstep",
                                     lockstep_timeout_s=float(lockstep_timeout_s), authority_key_file=key,
                                     authority_controller="sfc_responder",
                                     authority_keyring_file=rings.get("plant", "")),
                                params_files=[str(bringup_file("config", "plant.yaml"))], prefix=loop_at,
                                env=loop_env)
            if floods:
                time.sleep(0.5)        # the flood is on before the plant's step 0 (its startup settles 1 s)
            with CpuSampler(graph.nodes) as cpu:
                r = _plant_report(plant, timeout_s)
            rates = []
            for flood in floods:
                flood.stop(signal.SIGINT, timeout_s=10)
                lines = [ln for ln in flood.output().splitlines() if ln.startswith("{")]
                rep = json.loads(lines[-1]) if lines else {}
                rates.append(float(rep.get("rate_hz_achieved", 0.0)))
                report = rep if not input_flood else report
            if input_flood:
                report = {"rate_hz_achieved": sum(rates)}
    finally:
        if allocated:
            release_domain(domain)
    return dict(r, steps_per_10s=10.0 * r["steps"] / r["wall_s"], rogue=report, logs=logs, cpu=cpu.shares(),
                attacker=attacker, placement=cpu.placement)


def sign_verify_cost_us(n: int = 4000) -> tuple[float, float]:
    """Mean microseconds to sign and to verify one loop message (an outlet sample and a lag-4 NARX
    state, real sfc_interfaces messages, in this process)."""
    from sfc_contract import loop_auth as la
    from sfc_contract.authority import new_key
    from sfc_contract.narx import INPUT_NAMES, OUTPUT_NAMES
    from sfc_interfaces.msg import NarxState, OutletMeasurement

    key = new_key()
    om = OutletMeasurement(step=7, t_pm_k=300.0, t_tm_k=301.0, c_pm_kgkg=0.1, d10_m=1e-4, d50_m=2e-4,
                           d90_m=3e-4, particle_count=1000)
    sm = NarxState(step=7, lag=4, output_names=list(OUTPUT_NAMES), input_names=list(INPUT_NAMES),
                   y_history=[0.1] * 4 * len(OUTPUT_NAMES), u_history=[1e-7] * 4 * len(INPUT_NAMES), w_cryst=0.01,
                   valid=True)
    sign, verify = [], []
    for kind, msg, producer in ((la.OUTLET, om, la.PLANT_ID), (la.NARX_STATE, sm, la.ESTIMATOR_ID)):
        signer = la.LoopSigner(key, producer)
        v = la.InputVerifier({producer: key}, {kind: producer})
        t0 = time.perf_counter()
        signed = [signer.sign(kind, msg) for _ in range(n)]
        sign.append((time.perf_counter() - t0) / n)
        t0 = time.perf_counter()
        for sid, seq, tag in signed:
            assert v.check(kind, msg, sid, seq, tag) is None
            v.accept(kind, sid, seq, tag)
        verify.append((time.perf_counter() - t0) / n)
    return 1e6 * statistics.mean(sign), 1e6 * statistics.mean(verify)


def _median_cpu(runs: list, names) -> float:
    """The median over ``runs`` of the cores the nodes ``names`` used together."""
    return statistics.median(sum(r["cpu"].get(n, 0.0) for n in names) for r in runs) if runs else 0.0


def run(quick: bool = False) -> list[tuple[str, float, str]]:
    n = 100 if quick else 300
    repeats = 1 if quick else 2
    try:
        remote_placement()
        remote = True
    except RuntimeError as exc:
        remote = False
        print(f"sfc_bench.authority: the input flood from another host is not emulated here ({exc}); "
              "its figures (flood_inputs_lockstep_*) are left out, the shared-CPU ones reported", flush=True)
    clean, flood, signed_all, input_local = [], [], [], []
    pinned, input_remote = [], []
    rates, misses, input_rates = [], 0, []
    for _ in range(repeats):          # interleaved: the machine's load drifts between runs
        clean.append(measure(n)["steps_per_10s"])
        signed_all.append(measure(n, signed_all=True)["steps_per_10s"])
        f = measure(n, rogue="valid")
        flood.append(f["steps_per_10s"])
        misses += f["misses"]
        rates.append(float(f["rogue"].get("rate_hz_achieved", 0.0)))
        fl = measure(n, input_flood=True)
        input_local.append(fl)
        misses += fl["misses"]
        if remote:
            pinned.append(measure(n, signed_all=True, attacker="remote")["steps_per_10s"])
            fr = measure(n, input_flood=True, attacker="remote")
            input_remote.append(fr)
            misses += fr["misses"]
            input_rates.append(float(fr["rogue"].get("rate_hz_achieved", 0.0)))
        else:
            input_rates.append(float(fl["rogue"].get("rate_hz_achieved", 0.0)))
    inv = measure(n, rogue="mixed", rate_hz=INVALID_RATE_HZ)
    misses += inv["misses"]
    c, f = statistics.median(clean), statistics.median(flood)
    a = statistics.median(signed_all)
    fl = statistics.median(r["steps_per_10s"] for r in input_local)
    sign_us, verify_us = sign_verify_cost_us(1000 if quick else 4000)
    rows = [("lockstep_signed_steps_per_10s", round(c, 1), "steps"),
            ("lockstep_signed_all_steps_per_10s", round(a, 1), "steps"),
            ("flood_lockstep_steps_per_10s", round(f, 1), "steps"),
            ("flood_lockstep_ratio", round(f / c, 3) if c else 0.0, "x"),
            ("flood_invalid_lockstep_steps_per_10s", round(inv["steps_per_10s"], 1), "steps"),
            ("flood_rogue_msgs_per_s", round(statistics.median(rates), 1), "msg/s")]
    if remote:
        p = statistics.median(pinned)
        fr = statistics.median(r["steps_per_10s"] for r in input_remote)
        rows += [("lockstep_signed_all_pinned_steps_per_10s", round(p, 1), "steps"),
                 ("flood_inputs_lockstep_steps_per_10s", round(fr, 1), "steps"),
                 ("flood_inputs_lockstep_ratio", round(fr / p, 3) if p else 0.0, "x"),
                 ("flood_inputs_rogue_cpu", round(_median_cpu(input_remote, ("rogue_outlet", "rogue_state")), 3),
                  "cores"),
                 ("flood_inputs_consumers_cpu", round(_median_cpu(input_remote, ("estimator", "responder")), 3),
                  "cores")]
    rows += [("flood_inputs_lockstep_ratio_shared_cpus", round(fl / a, 3) if a else 0.0, "x"),
             ("flood_inputs_rogue_msgs_per_s", round(statistics.median(input_rates), 1), "msg/s"),
             ("flood_misses", float(misses), "steps"),
             ("loop_auth_sign_us", round(sign_us, 2), "us"),
             ("loop_auth_verify_us", round(verify_us, 2), "us")]
    return rows


if __name__ == "__main__":
    for name, value, unit in run(quick=False):
        print(f"{name}: {value} {unit}")
