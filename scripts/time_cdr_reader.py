"""The flood path's cost per sample, in-process: a forged (refused) sample's canonical bytes read from its
CDR bytes by the hand-written readers of an older commit (its sfc_ros/loop_wire.py and setpoint_wire.py,
read with ``git show``) against sfc_ros.cdr's of the checkout, old and new interleaved in chunks so that
the machine's load falls on both alike; the load average before and after. A measurement, not a test
(docs/authority.md, "One CDR reader"):

    source scripts/env.sh && python scripts/time_cdr_reader.py [COMMIT] [N]

COMMIT defaults to 4e9c8bf~1 (the last commit with the hand-written readers), N to 10000.
"""
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time

from rclpy.serialization import serialize_message

from sfc_contract import loop_auth as la
from sfc_contract.authority import new_key
from sfc_contract.narx import INPUT_NAMES, OUTPUT_NAMES
from sfc_interfaces.msg import FlowSetpoint, NarxState, OutletMeasurement
from sfc_ros import loop_wire, setpoint_wire

COMMIT = sys.argv[1] if len(sys.argv) > 1 else "4e9c8bf~1"
N = int(sys.argv[2]) if len(sys.argv) > 2 else 10000
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def load_old(name: str):
    """sfc_ros/<name>.py as it was at COMMIT, imported as a module of its own."""
    text = subprocess.run(["git", "-C", ROOT, "show", f"{COMMIT}:sfc_ros/sfc_ros/{name}.py"], check=True,
                          capture_output=True, text=True).stdout
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as fh:
        fh.write(text)
    spec = importlib.util.spec_from_file_location(f"old_{name}", fh.name)
    m = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(m)
    os.unlink(fh.name)
    return m


old = load_old("loop_wire")
old_sp = load_old("setpoint_wire")
CHUNK = 500
key, rogue_key = new_key(), new_key()
est = la.LoopSigner(rogue_key, la.ESTIMATOR_ID)       # the rogue signs with a key the consumer does not hold
sm = NarxState(step=7, lag=4, output_names=list(OUTPUT_NAMES), input_names=list(INPUT_NAMES),
               y_history=[0.1] * 4 * len(OUTPUT_NAMES), u_history=[1e-7] * 4 * len(INPUT_NAMES), w_cryst=0.01,
               valid=True)
sm.header.frame_id = "sfc_narx"
plant = la.LoopSigner(rogue_key, la.PLANT_ID)
om = OutletMeasurement(step=7, t_pm_k=300.0, t_tm_k=301.0, c_pm_kgkg=0.1, d10_m=1e-4, d50_m=2e-4, d90_m=3e-4,
                       particle_count=1000)
states, outlets = [], []
for i in range(N):            # every sample a new step and sequence, as a flood's
    sm.step = om.step = i
    est.sign_msg(la.NARX_STATE, sm)
    states.append(serialize_message(sm))
    plant.sign_msg(la.OUTLET, om)
    outlets.append(serialize_message(om))
sp = FlowSetpoint(step=3, q_pm_m3s=1e-7, q_air_m3s=2e-7, q_tm_m3s=3e-6, source="mpc", controller_id="rogue",
                  sequence=5)
sps = [serialize_message(sp)] * N
V_OLD = la.InputVerifier({la.ESTIMATOR_ID: key}, {la.NARX_STATE: la.ESTIMATOR_ID})
V_NEW = la.InputVerifier({la.ESTIMATOR_ID: key}, {la.NARX_STATE: la.ESTIMATOR_ID})


def refuse_all(canon, raws, v):
    for raw in raws:
        c = canon(raw)
        assert v.check(la.NARX_STATE, None, c.signer_id, c.sequence, c.tag, step=c.step, stamp_ns=c.stamp_ns,
                       canonical=c.canonical) is not None


def old_state(r):
    return old.canonical(la.NARX_STATE, r)


def new_state(r):
    return loop_wire.canonical(la.NARX_STATE, r, NarxState)


cases = {   # name: (old, new), each f(lo, hi) over the samples lo:hi
    "narx_state canonical": (lambda lo, hi: [old_state(r) for r in states[lo:hi]],
                             lambda lo, hi: [new_state(r) for r in states[lo:hi]]),
    "narx_state refusal (canonical + InputVerifier.check)": (
        lambda lo, hi: refuse_all(old_state, states[lo:hi], V_OLD),
        lambda lo, hi: refuse_all(new_state, states[lo:hi], V_NEW)),
    "outlet canonical": (lambda lo, hi: [old.canonical(la.OUTLET, r) for r in outlets[lo:hi]],
                         lambda lo, hi: [loop_wire.canonical(la.OUTLET, r, OutletMeasurement) for r in outlets[lo:hi]]),
    "setpoint parse": (lambda lo, hi: [old_sp.parse_setpoint(r) for r in sps[lo:hi]],
                       lambda lo, hi: [setpoint_wire.parse_setpoint(r, FlowSetpoint) for r in sps[lo:hi]]),
}
for r in states[:50] + outlets[:50]:          # the same bytes from both
    kind, t = (la.NARX_STATE, NarxState) if r in states else (la.OUTLET, OutletMeasurement)
    assert old.canonical(kind, r) == loop_wire.canonical(kind, r, t)


def timed_chunk(f, c):
    t0 = time.perf_counter()
    f(c, c + CHUNK)
    return time.perf_counter() - t0


def uptime():
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


print(f"old readers of {COMMIT}, new of the checkout")
print("uptime:", uptime())
print(f"{N} samples, old and new interleaved in chunks of {CHUNK}, 7 passes over all; us per sample (median):")
for name, (f_old, f_new) in cases.items():
    f_old(0, N), f_new(0, N)                  # warm: layouts built, caches filled
    ratios, o_all, n_all = [], [], []
    for _ in range(7):
        o = n = 0.0
        for c in range(0, N, CHUNK):
            o += timed_chunk(f_old, c)
            n += timed_chunk(f_new, c)
        o_all.append(o / N * 1e6)
        n_all.append(n / N * 1e6)
        ratios.append(n / o)
    print(f"{name}: old {statistics.median(o_all):.2f}, new {statistics.median(n_all):.2f}, "
          f"new/old {statistics.median(ratios):.3f} (passes {min(ratios):.3f}-{max(ratios):.3f})")
print("uptime:", uptime())
