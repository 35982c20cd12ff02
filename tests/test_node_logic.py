"""The nodes' ROS-free logic that the nodes and the in-process runner share: the estimator's release
rule (sfc_estimator.gate.StateGate) and the MPC node's choice of the state to answer
(sfc_mpc_node.answer.StateAnswerer.pick). No ROS, no solver."""
import numpy as np

from sfc_estimator.gate import StateGate
from sfc_estimator.narx import EstimatorConfig
from sfc_mpc_node.answer import StateAnswerer, narx_state

TS = 50.0


def y_of(k):
    return np.array([316.0 + 0.1 * k, 315.0, 0.18, 2.0e-4, 3.0e-4, 4.5e-4 + 1e-6 * k])


def u_of(k):
    return (3.0e-7 + 1e-9 * k, 3.3e-7, 1.0e-5)      # q_pm, q_air, q_tm


def test_a_state_is_released_once_its_input_and_feed_are_in():
    gate = StateGate(EstimatorConfig())
    for k in range(6):
        t = k * TS
        out = gate.on_outlet(k, t, y_of(k), 100)
        if k == 0:
            assert out.states == [] and out.wait       # no feed yet: wait for it
            out = gate.on_feed(t, 0.01)
            assert [r.state.step for r in out.states] == [0]
        else:
            # the plant's order: applied u_{k-1}, feed(t_k), outlet y_k -> released with the outlet
            assert [r.state.step for r in out.states] == [k] and not out.wait
        got = gate.on_input(k, *u_of(k))
        assert got.states == []
        if k + 1 < 6:
            assert gate.on_feed((k + 1) * TS, 0.01).states == []
    assert gate.released == 6
    assert [r.state.valid for r in out.states] == [True]      # lag 4 filled by step 5


def test_a_newer_sample_forces_out_the_pending_one_and_a_duplicate_is_ignored():
    gate = StateGate(EstimatorConfig())
    assert gate.on_feed(0.0, 0.01).states == []
    assert [r.state.step for r in gate.on_outlet(0, 0.0, y_of(0), 100).states] == [0]
    gate.on_feed(TS, 0.01)
    out = gate.on_outlet(1, TS, y_of(1), 100)         # u_0 missing: pending
    assert out.states == [] and out.wait
    out = gate.on_outlet(1, TS, y_of(1), 100)         # the same sample again
    assert out.ignored and out.warnings and gate.ignored == 1
    # the pending state was released as it was (forced), before the duplicate was refused
    assert [r.state.step for r in out.states] == [1]
    assert not out.states[0].state.valid
    assert "published after waiting" in out.states[0].reason


def test_the_wait_timeout_releases_the_pending_state_with_the_reason():
    cfg = EstimatorConfig(input_wait_timeout_s=3.0)
    gate = StateGate(cfg)
    out = gate.on_outlet(0, 0.0, y_of(0), 100)        # no feed
    assert out.wait and out.states == []
    out = gate.on_wait_timeout()
    assert [r.state.step for r in out.states] == [0]
    assert "published after waiting 3 s for inputs/feed" in out.states[0].reason
    assert gate.on_wait_timeout().states == []        # nothing pending any more


class _NoSolver(StateAnswerer):
    def __init__(self):          # pick() needs no controller
        self.answered = None
        self.stale_skipped = 0


def test_the_mpc_answers_the_newest_queued_state_and_not_a_repeat():
    ans = _NoSolver()
    chosen, skipped, line = ans.pick([(3, "a"), (5, "b"), (4, "c")])
    assert chosen == 1 and sorted(skipped) == [3, 4] and "answering the newest, step 5" in line
    ans.answered = "b"
    chosen, skipped, line = ans.pick([(5, "b")])     # the estimator republished it on a re-match
    assert chosen is None and skipped == [5] and "already answered" in line
    chosen, skipped, line = ans.pick([(6, "d")])
    assert chosen == 0 and skipped == [] and line is None
    assert ans.stale_skipped == 3


def test_w_cryst_comes_from_the_feed_when_configured_or_not_finite():
    fields = dict(step=4, y_history=[0.0] * 24, u_history=[1.0] * 16, output_names=[
        "t_pm_k", "t_tm_k", "c_pm_kgkg", "d10_m", "d50_m", "d90_m"],
        input_names=["q_pm_m3s", "q_tm_m3s", "q_air_m3s", "w_cryst"], lag=4, valid=True, reason="")
    assert narx_state(w_cryst=0.01, w_cryst_source="state", feed_w=0.002, **fields).w_cryst == 0.01
    assert narx_state(w_cryst=0.01, w_cryst_source="feed", feed_w=0.002, **fields).w_cryst == 0.002
    assert narx_state(w_cryst=float("nan"), w_cryst_source="state", feed_w=0.002, **fields).w_cryst == 0.002
    assert narx_state(w_cryst=0.01, w_cryst_source="feed", feed_w=None, **fields).w_cryst == 0.01


def test_a_restarted_estimator_primes_from_the_history_and_releases_the_newest_state_once():
    """Priming (a restarted estimator): the plant writers' history comes in any order (here every
    outlet first, then the applied setpoints, then the feeds); nothing is released before the end,
    then the newest step's state, valid and equal to the one an uninterrupted gate released."""
    n = 8
    ref = StateGate(EstimatorConfig())
    for k in range(n):
        ref.on_feed(k * TS, 0.01)
        if k:
            ref.on_input(k - 1, *u_of(k - 1))
        out = ref.on_outlet(k, k * TS, y_of(k), 100)
    expected = out.states[-1].state

    gate = StateGate(EstimatorConfig())
    gate.priming = True
    got = [gate.on_outlet(k, k * TS, y_of(k), 100) for k in range(n)]
    got += [gate.on_input(k, *u_of(k)) for k in range(n - 1)]
    got += [gate.on_feed(k * TS, 0.01) for k in range(n)]
    assert all(o.states == [] and not o.wait for o in got) and gate.primed == n and gate.released == 0
    out = gate.end_priming()
    assert [r.state.step for r in out.states] == [n - 1] and gate.released == 1
    st = out.states[0].state
    assert st.valid and np.array_equal(st.y_history, expected.y_history)
    assert np.array_equal(st.u_history, expected.u_history) and st.w_cryst == expected.w_cryst
    assert gate.end_priming().states == []           # once
    # and from then on as usual: the next outlet with its inputs is released at once
    gate.on_input(n - 1, *u_of(n - 1))
    gate.on_feed(n * TS, 0.01)
    assert [r.state.step for r in gate.on_outlet(n, n * TS, y_of(n), 100).states] == [n]
