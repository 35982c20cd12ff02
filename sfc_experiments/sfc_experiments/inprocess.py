"""A closed loop in one process, in lockstep, on the ROS-free logic the nodes run (no ROS import).

The graph is :func:`sfc_contract.graph.closed_loop_graph`'s, the one the launch file and ``sfc run``
start: each node's configuration is built from its parameter file and the spec's values the way
the node builds it (``sfc_ros.params.declare_config``; :func:`node_config`), and each node's own
ROS-free logic runs, in the order its messages would arrive:

* plant: :class:`sfc_plant.lockstep.PlantLoop` around :func:`sfc_plant.config.build_runner`'s
  runner (the plant node's state machine; this module plays its timers and messages);
* estimator: :class:`sfc_estimator.gate.StateGate` (the estimator node's release rule) gets the
  applied input u_{k-1}, the feed and the outlet y_k of each sample;
* controller: :class:`sfc_mpc_node.answer.StateAnswerer` (the MPC node's state handling, solve,
  fallback and diagnostics) answers every state it releases.

The plant's wall-time gating (start-up waits, settle, linger, the lockstep timeout) has nothing to
wait for here and is not used. What crosses a topic in the graph crosses the same conversion here:
stamps go through builtin_interfaces/Time's integer nanoseconds (:func:`stamp_round_trip`), the
particle count through uint32, the NARX histories through flat float64 lists; every other field is
a float64 on the wire, so a run here gives bit for bit the applied setpoints and outlets of the
graph for the same seeds (tests/test_case_study2_inprocess.py runs both, for every model). Not
reproduced: what a late message changes in the graph (a lockstep miss after
``lockstep_timeout_s``, an estimator state forced out after ``input_wait_timeout_s``), and with
``w_cryst_source: feed`` the graph's MPC may see the feed of step k only after the state of step k.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional

import numpy as np

from sfc_contract import topics
from sfc_contract.config import from_parameters, node_value, param_specs
from sfc_contract.graph import closed_loop_graph
from sfc_contract.narx import INPUT_NAMES, OUTPUT_NAMES
from sfc_contract.scenario import Scenario
from sfc_contract.yamlio import load_yaml

#: the plant node's wall-time gating, unused in lockstep without processes (set to "no wait")
PLANT_GATING = {"startup_min_outlet_subscribers": 0, "startup_min_setpoint_publishers": 0,
                "startup_min_diagnostics_subscribers": 0, "startup_settle_s": 0.0,
                "startup_outlet_subscriber_nodes": "", "startup_diagnostics_subscriber_nodes": "",
                "startup_state_subscriber_nodes": ""}
#: what only the processes need: sim time, the command authority (nothing crosses a network here)
PROCESS_ONLY = ("use_sim_time", "authority_key_file")


# ------------------------------------------------------------------------------ configuration
def file_parameters(node: str, params_file) -> Dict[str, Any]:
    """``ros__parameters`` of ``node`` (its ROS node name) in a parameter file."""
    path = Path(params_file)
    doc = load_yaml(path, what="parameter file")
    if not isinstance(doc, Mapping) or node not in doc or "ros__parameters" not in (doc[node] or {}):
        raise ValueError(f"parameter file {path}: no {node}.ros__parameters")
    return dict(doc[node]["ros__parameters"])


def node_values(node) -> Dict[str, Any]:
    """A :class:`sfc_contract.graph.NodeSpec`'s parameters: its file's, then its single values."""
    values = file_parameters(node.name, node.params_file) if node.params_file else {}
    values.update(node.parameters)
    for key in PROCESS_ONLY:
        values.pop(key, None)
    return values


def node_config(cls, values: Mapping[str, Any], **extra):
    """``cls`` from parameter values as ``sfc_ros.params.declare_config`` builds it: every
    parameter at its default unless given, arrays that are not set read as empty, float arrays as
    floats, each value checked (ValueError names it), then ``from_parameters``."""
    out = {spec.name: node_value(spec, values.get(spec.name, spec.default)) for spec in param_specs(cls)}
    return from_parameters(cls, out, **extra)


@dataclass
class LoopConfig:
    """The three configurations of one closed loop."""

    plant: Any            # sfc_plant.config.PlantNodeConfig
    estimator: Any        # sfc_estimator.narx.EstimatorConfig
    mpc: Any              # sfc_mpc_node.mpc.MpcConfig
    mpc_node: Any         # sfc_mpc_node.node_config.MpcNodeConfig


def loop_config(scenario: Scenario, model: str, model_path: str = "",
                params_files: Optional[Mapping[str, str]] = None) -> LoopConfig:
    """The configurations the graph's nodes build for ``scenario`` with this surrogate: the graph
    of :func:`sfc_contract.graph.closed_loop_graph` (``params_files``: role -> parameter file),
    each node's file and values, the plant's wall-time gating off."""
    from sfc_estimator.narx import EstimatorConfig
    from sfc_mpc_node.mpc import MpcConfig
    from sfc_mpc_node.node_config import MpcNodeConfig
    from sfc_plant.config import PlantNodeConfig

    spec = closed_loop_graph(scenario, model, model_path=model_path, params_files=params_files)
    plant = dict(node_values(spec.node("plant")), **PLANT_GATING)
    estimator = node_values(spec.node("estimator"))
    mpc = node_values(spec.node("mpc"))
    return LoopConfig(plant=node_config(PlantNodeConfig, plant),
                      estimator=node_config(EstimatorConfig, estimator),
                      mpc=node_config(MpcConfig, mpc), mpc_node=node_config(MpcNodeConfig, mpc))


# ------------------------------------------------------------------------------ wire conversions
def stamp_round_trip(t_s: float) -> float:
    """Seconds through builtin_interfaces/Time (sfc_ros.time.to_time_msg then from_time_msg)."""
    ns = int(round(t_s * 1e9))
    return ns // 1_000_000_000 + (ns % 1_000_000_000) * 1e-9


def _uint32(n) -> int:
    return int(max(0, min(2**32 - 1, n)))


# ------------------------------------------------------------------------------ the run
@dataclass
class InProcessRun:
    """The series of one closed loop (SI; flows in wire order q_pm, q_air, q_tm like the topics)."""

    outlet_step: np.ndarray                 # (K+1,) steps 0..K
    outlet_t_s: np.ndarray                  # (K+1,) plant time of each sample
    outlet_y: np.ndarray                    # (K+1, 6) OUTPUT_NAMES
    particle_count: np.ndarray              # (K+1,)
    feed_w_cryst: np.ndarray                # (K+1,) w_cryst published with each sample
    applied_step: np.ndarray                # (K,) steps 0..K-1
    applied_q_m3s: np.ndarray               # (K, 3) q_pm, q_air, q_tm applied during [t_k, t_k+1)
    applied_source: List[str]
    applied_held: np.ndarray                # (K,) the plant held the previous setpoint (never here)
    narx_step: np.ndarray                   # (K+1,) one state per sample
    narx_valid: np.ndarray
    narx_reason: List[str]
    diagnostics: List[dict]                 # one per MPC answer (the MpcDiagnostics fields)
    setpoint_q_m3s: np.ndarray              # (K+1, 3) what the MPC published (the last one unused)
    plant_counters: Dict[str, int]
    wall_s: float
    build_s: float
    scenario: Optional[Scenario] = None
    config: Optional[LoopConfig] = field(default=None, repr=False)

    def tables(self) -> dict:
        """topic -> DataFrame with the columns of the bag's tables (sfc_bags.analyze) that the
        KPIs read: /sfc/mpc/diagnostics, /sfc/plant/outlet, /sfc/estimator/narx_state,
        /sfc/plant/applied_setpoint."""
        import pandas as pd

        outlet = pd.DataFrame({"step": self.outlet_step, "stamp_s": self.outlet_t_s,
                               **{n: self.outlet_y[:, i] for i, n in enumerate(OUTPUT_NAMES)},
                               "particle_count": self.particle_count})
        applied = pd.DataFrame({"step": self.applied_step, "q_pm_m3s": self.applied_q_m3s[:, 0],
                                "q_air_m3s": self.applied_q_m3s[:, 1], "q_tm_m3s": self.applied_q_m3s[:, 2],
                                "source": self.applied_source, "held": self.applied_held})
        narx = pd.DataFrame({"step": self.narx_step, "valid": self.narx_valid, "reason": self.narx_reason})
        diag = pd.DataFrame(self.diagnostics)
        return {topics.OUTLET: outlet, topics.APPLIED_SETPOINT: applied, topics.NARX_STATE: narx,
                topics.MPC_DIAGNOSTICS: diag}

    def kpis(self) -> dict:
        """The control KPIs of the run, computed as from a bag (sfc_experiments.kpi.control_kpis)."""
        from sfc_experiments.kpi import control_kpis

        return control_kpis(self.tables())

    def arrays(self) -> Dict[str, np.ndarray]:
        """The numeric series for an .npz (np.savez)."""
        return {"outlet_step": self.outlet_step, "outlet_t_s": self.outlet_t_s, "outlet_y": self.outlet_y,
                "particle_count": self.particle_count, "feed_w_cryst": self.feed_w_cryst,
                "applied_step": self.applied_step, "applied_q_m3s": self.applied_q_m3s,
                "applied_held": self.applied_held,
                "narx_step": self.narx_step, "narx_valid": self.narx_valid,
                "setpoint_q_m3s": self.setpoint_q_m3s,
                "solve_time_s": np.array([d["solve_time_s"] for d in self.diagnostics], dtype=float),
                "stage_cost": np.array([d["stage_cost"] for d in self.diagnostics], dtype=float),
                "fallback": np.array([d["fallback"] for d in self.diagnostics], dtype=bool)}


def _state_message(rel) -> dict:
    """A released state as the NarxState message carries it (stamp through the wire's ns)."""
    st = rel.state
    return {"y_history": st.y_history.reshape(-1).tolist(), "u_history": st.u_history.reshape(-1).tolist(),
            "w_cryst": float(st.w_cryst), "lag": int(st.lag), "step": int(st.step),
            "stamp_s": stamp_round_trip(st.t_s), "valid": bool(st.valid), "reason": rel.reason}


def run_inprocess(scenario: Scenario, model: str, model_path: str = "",
                  params_files: Optional[Mapping[str, str]] = None, artifact=None) -> InProcessRun:
    """One closed loop of ``scenario`` with the surrogate ``model`` (artifact ``model_path``, default
    the shipped one), lockstep in this process. ``artifact``: an already loaded SurrogateArtifact."""
    from sfc_estimator.gate import StateGate
    from sfc_mpc_node.answer import StateAnswerer
    from sfc_plant import lockstep as ls
    from sfc_plant.config import build_runner

    t0 = time.monotonic()
    cfg = loop_config(scenario, model, model_path, params_files)
    answerer = StateAnswerer.build(cfg.mpc, cfg.mpc_node, artifact)
    runner = build_runner(cfg.plant)
    loop = ls.PlantLoop(cfg.plant, runner, clock=time.monotonic)
    gate = StateGate(cfg.estimator)
    build_s = time.monotonic() - t0

    outlets: list = []
    applied: list = []
    states: list = []
    diags: list = []
    setpoints: list = []

    def released(out) -> List[dict]:
        return [_state_message(rel) for rel in out.states]

    def deliver(actions) -> List[dict]:
        """The plant's publications, in the node's order, to the estimator (and the feed to the
        controller); the states the estimator releases."""
        out = []
        for a in actions:
            if isinstance(a, ls.PublishApplied):
                f = a.flows
                applied.append((a.step, f.q_pm_m3s, f.q_air_m3s, f.q_tm_m3s, f.source, bool(getattr(a, "held", False))))
                out += released(gate.on_input(a.step, f.q_pm_m3s, f.q_air_m3s, f.q_tm_m3s))
            elif isinstance(a, ls.PublishSample):
                stamp = stamp_round_trip(a.t_s)
                y = [float(v) for v in a.y]
                count = _uint32(a.particle_count)
                outlets.append((a.step, a.t_s, y, count, float(a.feed.w_cryst)))
                answerer.on_feed(a.feed.w_cryst)           # the MPC node's feed subscription
                out += released(gate.on_feed(stamp, a.feed.w_cryst))
                out += released(gate.on_outlet(a.step, stamp, y, count))
        return out

    def answer(msg: dict):
        key = (msg["step"], msg["stamp_s"])
        chosen, _, _ = answerer.pick([(msg["step"], key)])
        if chosen is None:
            return None
        ans = answerer.answer(key, step=msg["step"], y_history=msg["y_history"], u_history=msg["u_history"],
                              w_cryst=msg["w_cryst"], output_names=OUTPUT_NAMES, input_names=INPUT_NAMES,
                              lag=msg["lag"], valid=msg["valid"], reason=msg["reason"])
        diags.append(ans.diagnostics)
        setpoints.append((ans.q_pm_m3s, ans.q_air_m3s, ans.q_tm_m3s))
        return ls.Setpoint(q_pm_m3s=ans.q_pm_m3s, q_air_m3s=ans.q_air_m3s, q_tm_m3s=ans.q_tm_m3s,
                           source=ans.source, step=ans.step, stamp_s=msg["stamp_s"])

    pending = deliver(loop.on_startup_tick(0, 0))
    if loop.phase != "running":
        raise RuntimeError(f"the plant did not start (phase {loop.phase})")
    while pending:
        msg = pending.pop(0)
        states.append((msg["step"], msg["valid"], msg["reason"]))
        sp = answer(msg)
        if sp is not None:
            pending.extend(deliver(loop.on_setpoint(sp)))
    if loop.phase != "done":
        raise RuntimeError(f"closed loop stopped at plant step {runner.step} before max_steps "
                           f"{cfg.plant.max_steps} (no state to answer)")
    o_step, o_t, o_y, o_n, o_w = zip(*outlets)
    a_step, a_pm, a_air, a_tm, a_src, a_held = zip(*applied)
    n_step, n_valid, n_reason = zip(*states)
    return InProcessRun(
        outlet_step=np.array(o_step, dtype=np.int64), outlet_t_s=np.array(o_t, dtype=float),
        outlet_y=np.array(o_y, dtype=float), particle_count=np.array(o_n, dtype=np.int64),
        feed_w_cryst=np.array(o_w, dtype=float), applied_step=np.array(a_step, dtype=np.int64),
        applied_q_m3s=np.column_stack([a_pm, a_air, a_tm]).astype(float), applied_source=list(a_src),
        applied_held=np.array(a_held, dtype=bool),
        narx_step=np.array(n_step, dtype=np.int64), narx_valid=np.array(n_valid, dtype=bool),
        narx_reason=list(n_reason), diagnostics=diags, setpoint_q_m3s=np.array(setpoints, dtype=float),
        plant_counters={"misses": loop.misses, "refused": loop.refused, "accepted": loop.accepted},
        wall_s=time.monotonic() - t0, build_s=build_s, scenario=scenario, config=cfg)
