"""Test publisher: a real ROS node process that publishes the sfc topic contract.

Used by the topic-level tests, the recorder benchmark and ``make_reference``.  Two modes:

* ``loop`` — per step k the traffic of one closed-loop sample (/clock, /sfc/plant/outlet,
  /sfc/plant/psd, /sfc/plant/feed, /sfc/setpoint, /sfc/plant/applied_setpoint,
  /sfc/estimator/narx_state, /sfc/mpc/diagnostics,
  /diagnostics every 10 steps).  The content is *synthetic* (a deterministic function of k and the
  seed, :func:`loop_messages`, so a test can rebuild exactly what was sent) with plausible SI
  magnitudes; it is not a plant simulation.
* ``rate`` — OutletMeasurement at a fixed rate (``--rate-hz``) for ``--duration-s``; ``step`` counts
  from 0, so a recorder can be checked for lost messages. ``--msg setpoint`` sends FlowSetpoint
  instead (a flood on /sfc/setpoint: flows inside the window, source manual, ``step`` =
  ``--setpoint-step`` or, when that is negative, the message counter).

Both wait until every publisher has ``--wait-subscribers`` matched subscriptions (timeout
``--wait-timeout-s``) before publishing, and until reliable deliveries are acknowledged at the end.
Prints one JSON line with what was published. Exit code 0; 3 when no subscriber came; 130 on
SIGINT / SIGTERM. ROS arguments may follow (``--ros-args ...``).
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys
import time

import numpy as np

from sfc_contract.narx import INPUT_NAMES, OUTPUT_NAMES
from sfc_contract.narx import SAMPLE_TIME_S as SAMPLE_S
from sfc_contract.units import M3S_PER_ML_MIN as ML_MIN
from sfc_contract.window import D90_MAX_M

# topic -> (type, durability) ; all reliable
TOPICS = {
    "/clock": ("rosgraph_msgs/msg/Clock", "volatile"),
    "/sfc/plant/feed": ("sfc_interfaces/msg/FeedCondition", "transient_local"),
    "/sfc/setpoint": ("sfc_interfaces/msg/FlowSetpoint", "transient_local"),
    "/sfc/plant/applied_setpoint": ("sfc_interfaces/msg/FlowSetpoint", "transient_local"),
    "/sfc/plant/outlet": ("sfc_interfaces/msg/OutletMeasurement", "volatile"),
    "/sfc/plant/psd": ("sfc_interfaces/msg/ParticleSizeDistribution", "volatile"),
    "/sfc/estimator/narx_state": ("sfc_interfaces/msg/NarxState", "volatile"),
    "/sfc/mpc/diagnostics": ("sfc_interfaces/msg/MpcDiagnostics", "volatile"),
    "/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", "volatile"),
}


def _stamp(t_s: float):
    from builtin_interfaces.msg import Time
    sec = int(np.floor(t_s))
    return Time(sec=sec, nanosec=int(round((t_s - sec) * 1e9)) % 1_000_000_000)


def _w_cryst(k: int) -> float:
    return 0.01 if k < 35 else 0.001


def _flows(k: int) -> tuple[float, float, float]:
    """Synthetic piecewise-constant flow setpoints [m^3/s] (changing every 7 steps)."""
    r = np.random.default_rng([11, k // 7])
    return (float(r.uniform(15, 35)) * ML_MIN, float(r.uniform(15, 35)) * ML_MIN,
            float(r.uniform(300, 800)) * ML_MIN)


def _outputs(k: int, seed: int) -> list[float]:
    r = np.random.default_rng([seed, max(k, 0), 1])
    k = max(k, 0)
    q_pm, q_air, q_tm = _flows(max(k - 1, 0))
    spread = 0.05 if _w_cryst(k) > 0.005 else 0.18     # low w_cryst -> more slug-to-slug spread
    d50 = 300e-6 + 2.0 * (q_pm / ML_MIN - 15) * 1e-6 + r.normal(0, spread * 40e-6)
    d10 = 0.7 * d50 + r.normal(0, 5e-6)
    d90 = 1.75 * d50 + abs(r.normal(0, spread * 300e-6))
    t_pm = 316.2 + 0.002 * (q_tm / ML_MIN - 600) + r.normal(0, 0.05)
    t_tm = t_pm - 0.1 + r.normal(0, 0.05)
    c = 0.180 + 0.0005 * (q_pm / ML_MIN - 20) + r.normal(0, 2e-4)
    return [t_pm, t_tm, c, d10, d50, d90]


def loop_messages(k: int, seed: int = 0) -> list[tuple[str, object]]:
    """The messages of closed-loop step k, in publishing order (deterministic in k, seed)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Header

    from sfc_interfaces.msg import (
        FeedCondition,
        FlowSetpoint,
        MpcDiagnostics,
        NarxState,
        OutletMeasurement,
        ParticleSizeDistribution,
    )

    t = k * SAMPLE_S
    hdr = Header(stamp=_stamp(t), frame_id="sfc_outlet")
    out: list[tuple[str, object]] = [("/clock", Clock(clock=_stamp(t)))]
    if k == 0 or _w_cryst(k) != _w_cryst(k - 1):
        out.append(("/sfc/plant/feed", FeedCondition(
            header=Header(stamp=_stamp(t), frame_id="sfc_inlet"), w_cryst=_w_cryst(k),
            c_in_kgkg=0.19, t_pm_in_k=323.15, t_tm_in_k=323.15)))
    y = _outputs(k, seed)
    r = np.random.default_rng([seed, k, 2])
    n = int(r.integers(80, 400))
    out.append(("/sfc/plant/outlet", OutletMeasurement(
        header=hdr, step=k, t_pm_k=y[0], t_tm_k=y[1], c_pm_kgkg=y[2], d10_m=y[3], d50_m=y[4],
        d90_m=y[5], particle_count=n)))
    edges = np.linspace(0.0, 1.2e-3, 25)
    sizes = np.clip(r.normal(y[4], (y[5] - y[3]) / 2.56, n), 1e-6, 1.19e-3)
    counts, _ = np.histogram(sizes, edges)
    out.append(("/sfc/plant/psd", ParticleSizeDistribution(
        header=hdr, step=k, bin_edges_m=edges.tolist(), counts=counts.astype(float).tolist())))
    ys = [_outputs(k - i, seed) for i in range(4)]
    us = []
    for i in range(4):
        qp, qa, qt = _flows(max(k - 1 - i, 0))
        us.append([qp, qt, qa, _w_cryst(k - 1 - i)])
    valid = k >= 4
    out.append(("/sfc/estimator/narx_state", NarxState(
        header=hdr, step=k, lag=4, output_names=OUTPUT_NAMES, input_names=INPUT_NAMES,
        y_history=[v for row in ys for v in row], u_history=[v for row in us for v in row],
        w_cryst=_w_cryst(k), valid=valid, reason="" if valid else "history not yet full")))
    q_pm, q_air, q_tm = _flows(k)
    n_sc, horizon = 3, 20
    pred = (y[5] + np.outer(np.array([-1.0, 0.0, 1.0]) * 30e-6, np.linspace(0.2, 1, horizon))
            + r.normal(0, 5e-6, (n_sc, horizon)))
    ok = bool(r.random() > 0.03)
    stage = -1e5 * y[4] - 1e3 * q_pm * 1000.0 + 1e2 * q_tm * 1000.0
    out.append(("/sfc/mpc/diagnostics", MpcDiagnostics(
        header=hdr, step=k, model_kind="cqr", success=ok, fallback=not ok,
        status="Solve_Succeeded" if ok else "Maximum_Iterations_Exceeded",
        fallback_reason="" if ok else "solver did not converge; held last setpoint",
        solve_time_s=float(r.gamma(4.0, 0.4)), iterations=int(r.integers(8, 60)),
        cost=float(stage * horizon + r.normal(0, 0.1)), stage_cost=float(stage),
        n_scenarios=n_sc, horizon=horizon, predicted_d90_m=pred.ravel().tolist(),
        d90_max_m=D90_MAX_M, backoff_m=float(D90_MAX_M - pred[:, 0].max()),
        q_pm_m3s=q_pm, q_air_m3s=q_air, q_tm_m3s=q_tm)))
    sp = FlowSetpoint(header=hdr, step=k, q_pm_m3s=q_pm, q_air_m3s=q_air, q_tm_m3s=q_tm,
                      source=FlowSetpoint.SOURCE_MPC if ok else FlowSetpoint.SOURCE_FALLBACK)
    out.append(("/sfc/setpoint", sp))
    out.append(("/sfc/plant/applied_setpoint", FlowSetpoint(
        header=hdr, step=k, q_pm_m3s=q_pm, q_air_m3s=q_air, q_tm_m3s=q_tm, source=sp.source)))
    if k % 10 == 0:
        out.append(("/diagnostics", DiagnosticArray(header=Header(stamp=_stamp(t)), status=[
            DiagnosticStatus(level=DiagnosticStatus.OK, name="sfc_plant: simulator",
                             message="running", hardware_id="sim",
                             values=[KeyValue(key="step", value=str(k))])])))
    return out


def bench_message(i: int, t_ns: int):
    from builtin_interfaces.msg import Time
    from std_msgs.msg import Header

    from sfc_interfaces.msg import OutletMeasurement
    return OutletMeasurement(
        header=Header(stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id="sfc_outlet"),
        step=i, t_pm_k=316.2, t_tm_k=316.1, c_pm_kgkg=0.18, d10_m=2.4e-4, d50_m=3.4e-4,
        d90_m=5.5e-4, particle_count=200)


def flood_setpoint(i: int, t_ns: int, step: int = -1):
    """The i-th FlowSetpoint of ``rate --msg setpoint`` (20 / 20 / 600 mL/min, source manual)."""
    from builtin_interfaces.msg import Time
    from std_msgs.msg import Header

    from sfc_interfaces.msg import FlowSetpoint
    return FlowSetpoint(
        header=Header(stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id="sfc_flood"),
        step=i if step < 0 else step, q_pm_m3s=20 * ML_MIN, q_air_m3s=20 * ML_MIN,
        q_tm_m3s=600 * ML_MIN, source="manual")


def import_msg_type(type_name: str):
    """'pkg/msg/Type' -> the generated Python message class."""
    pkg, ns, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{ns}"), name)


def main(argv=None) -> int:
    """Publish, print the JSON report; exit 0, 3 when no subscriber came, 130 on SIGINT (the
    report then says ``"interrupted": true`` with what was published so far)."""
    ap = argparse.ArgumentParser(prog="demo_publisher", description=__doc__.split("\n")[0])
    ap.add_argument("--mode", choices=["loop", "rate"], default="loop")
    ap.add_argument("--steps", type=int, default=40, help="loop: number of steps")
    ap.add_argument("--period-s", type=float, default=0.02, help="loop: wall time per step")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate-hz", type=float, default=1000.0, help="rate: messages per second")
    ap.add_argument("--duration-s", type=float, default=10.0, help="rate: publishing time")
    ap.add_argument("--topic", default="/sfc/plant/outlet", help="rate: topic")
    ap.add_argument("--msg", choices=["outlet", "setpoint"], default="outlet",
                    help="rate: OutletMeasurement or FlowSetpoint messages")
    ap.add_argument("--setpoint-step", type=int, default=-1,
                    help="rate --msg setpoint: the step field (< 0: the message counter)")
    ap.add_argument("--durability", choices=["volatile", "transient_local"], default="volatile",
                    help="rate: publisher durability")
    ap.add_argument("--depth", type=int, default=1000, help="publisher queue depth")
    ap.add_argument("--wait-subscribers", type=int, default=1)
    ap.add_argument("--wait-timeout-s", type=float, default=20.0)
    import rclpy
    from rclpy.utilities import remove_ros_args

    # ROS arguments (``--ros-args ...``, as sfc_ros.launcher and ``ros2 run`` pass them) go to rclpy
    full = list(sys.argv) if argv is None else ["demo_publisher", *argv]
    a = ap.parse_args(remove_ros_args(full)[1:])

    rclpy.init(args=full)
    node = None
    counts: dict = {}
    try:
        try:
            node = rclpy.create_node("sfc_demo_publisher")
            return _publish(node, a, counts)
        except Exception:
            if rclpy.ok():
                raise
            raise KeyboardInterrupt from None   # SIGINT/SIGTERM shut the context down mid-call
    except KeyboardInterrupt:
        print(json.dumps({"interrupted": True, "published": counts}), flush=True)
        return 130
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def _publish(node, a, counts: dict) -> int:
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    pubs = {}
    rate_type = ("sfc_interfaces/msg/FlowSetpoint" if a.msg == "setpoint"
                 else "sfc_interfaces/msg/OutletMeasurement")
    topics = TOPICS if a.mode == "loop" else {a.topic: (rate_type, a.durability)}
    for name, (typ, durability) in topics.items():
        qos = QoSProfile(depth=a.depth, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if durability == "transient_local"
                         else DurabilityPolicy.VOLATILE)
        pubs[name] = node.create_publisher(import_msg_type(typ), name, qos)
    deadline = time.monotonic() + a.wait_timeout_s
    while any(p.get_subscription_count() < a.wait_subscribers for p in pubs.values()):
        if time.monotonic() > deadline:
            missing = [n for n, p in pubs.items() if p.get_subscription_count() < a.wait_subscribers]
            print(json.dumps({"error": f"no subscriber on {missing} after {a.wait_timeout_s} s"}),
                  flush=True)
            return 3
        time.sleep(0.02)
    counts.update({n: 0 for n in pubs})
    t0 = time.monotonic()
    waited = t0 - (deadline - a.wait_timeout_s)
    if a.mode == "loop":
        for k in range(a.steps):
            for name, msg in loop_messages(k, a.seed):
                pubs[name].publish(msg)
                counts[name] += 1
            target = t0 + (k + 1) * a.period_s
            while (d := target - time.monotonic()) > 0:
                time.sleep(d)
    else:
        n = int(round(a.rate_hz * a.duration_s))
        pub = pubs[a.topic]
        for i in range(n):
            target = t0 + i / a.rate_hz
            while (d := target - time.monotonic()) > 0:
                time.sleep(d)
            pub.publish(flood_setpoint(i, time.time_ns(), a.setpoint_step) if a.msg == "setpoint"
                        else bench_message(i, time.time_ns()))
            counts[a.topic] = i + 1
    elapsed = time.monotonic() - t0
    t1 = time.monotonic()
    acked = all(p.wait_for_all_acked(Duration(seconds=10)) for p in pubs.values())
    print(json.dumps({"published": counts, "elapsed_s": elapsed, "acked": acked,
                      "waited_for_subscribers_s": waited, "ack_wait_s": time.monotonic() - t1}),
          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
