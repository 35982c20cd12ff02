"""Configuration of the multi-stage MPC: one dataclass, SI units, every weight a parameter.

Each field is also a parameter of the MPC node (``sfc_contract.config.param``: name, default,
range, description); ``sfc_ros.params.declare_config`` declares them, and
sfc_bringup/config/mpc.yaml lists them at these defaults.

Cost (the paper's economic cost function; SI units m, kg/s, m^3/s):

    stage j = 0..N-1, branch b:
        l = -gamma_d50 * d50_{b,j} [m] - gamma_mpm * mdot_PM,j [kg/s] + gamma_mtm * mdot_TM,j [kg/s]
            + r_mpm * (Delta mdot_PM,j)^2 + r_mtm * (Delta mdot_TM,j)^2 + r_qair * (Delta Q_air,j)^2
    terminal:   V_f = -gamma_d50 * d50_{b,N}
    soft bound: d90_{b,j} <= d90_max_m + eps_{b,j}, eps >= 0, for j = 1..N, penalty slack_penalty * eps [m]

Tracking objective (``objective="tracking"``, the paper's third experiment): the d50 terms become
a quadratic penalty on the distance to a target, everything else stays:

    stage:      l = gamma_track_d50 * (d50_{b,j} - d50_target_m)^2 - gamma_mpm * mdot_PM,j
                    + gamma_mtm * mdot_TM,j + (the same move penalties)
    terminal:   V_f = gamma_track_d50 * (d50_{b,N} - d50_target_m)^2

with mdot = rho_pm * Q_PM and rho_tm * Q_TM, Delta u_0 = u_0 - u_prev (the last applied input),
branch weights equal (1/n_branches) on the economic and move terms, the slack penalty per scenario
(not divided by the number of branches, as in do-mpc's soft constraints). The model and this cost
are documented in docs/model.md.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Dict, Optional, Tuple

from sfc_contract.config import check_value, param, param_specs
from sfc_contract.narx import DECISION_NAMES, OUTPUT_NAMES
from sfc_contract.window import D90_MAX_M, FLOW_WINDOW_M3S, NOMINAL_FLOWS_M3S

#: sqp: the condensed SQP written for this problem (sfc_mpc_node.mpc.sqp, Ipopt as its fallback);
#: ipopt / sqpmethod / fatrop: CasADi's solvers on the full NLP (sfc_mpc_node.mpc.problem)
SOLVERS = ("sqp", "ipopt", "sqpmethod", "fatrop")
#: the solvers of CasADi's nlpsol (MultiStageMpc); "sqp" builds one of them, ipopt, as its fallback
CASADI_SOLVERS = ("ipopt", "sqpmethod", "fatrop")
SHOOTING = ("multiple", "lifted", "single", "chain")
HESSIANS = ("exact", "limited-memory")
CONTINUATIONS = ("nominal", "branch")
OBJECTIVES = ("economic", "tracking")
MU_STRATEGIES = ("adaptive", "monotone")
#: what uncertain_outputs may name ("all": every output)
UNCERTAIN_CHOICES = OUTPUT_NAMES + ("all",)
#: upper end of the weight ranges (a weight is a non-negative finite number)
BIG = 1e30


@dataclass
class MpcConfig:
    """Every option and weight of the MPC (validated on construction: ValueError names the field).
    ``m_bll`` None = the artifact's m; ``uncertain_outputs`` "all" or a tuple of output names."""

    # --- horizon and tree --------------------------------------------------------------------
    horizon: int = param(20, "prediction horizon N [samples of 50 s]", lo=1, hi=200)
    robust_horizon: int = param(1, "branching stages (1: branch once, 3 scenarios for cqr/bll; 0: no branching)",
                                lo=0, hi=1)
    # after the robust horizon: "nominal" = each branch continues with the nominal (mean/median)
    # model from its own NARX history; "branch" = each branch keeps its own quantile /
    # mu -/+ m sigma model over the whole horizon
    branch_continuation: str = param("nominal", "model of each branch after the robust horizon",
                                     choices=CONTINUATIONS)
    # which outputs carry the uncertainty in the branches ("all" or a tuple of output names);
    # the paper branches on the constrained state(s) only, the others follow the nominal model
    uncertain_outputs: Any = param(("d90_m",), "outputs carrying the branch uncertainty (['all']: every output)",
                                   choices=UNCERTAIN_CHOICES)
    m_bll: Optional[float] = param(None, "BLL branch multiple m: mu -/+ m sigma (-1: the artifact's m)",
                                   lo=-1.0, hi=10.0, ros_default=-1.0)
    # --- economic cost -------------------------------------------------------------------------
    objective: str = param("economic", "economic: -gamma_d50 d50; tracking: gamma_track_d50 (d50 - d50_target_m)^2 "
                           "(both with the flow and move terms)", choices=OBJECTIVES)
    gamma_d50: float = param(1e5, "economic weight on d50 [1/m]", lo=0.0, hi=BIG)
    gamma_mpm: float = param(1e3, "economic weight on mdot_PM [s/kg]", lo=0.0, hi=BIG)
    gamma_mtm: float = param(1e2, "economic weight on mdot_TM [s/kg]", lo=0.0, hi=BIG)
    r_mpm: float = param(5e10, "move penalty on mdot_PM [(s/kg)^2]", lo=0.0, hi=BIG)
    r_mtm: float = param(5e9, "move penalty on mdot_TM [(s/kg)^2]", lo=0.0, hi=BIG)
    r_qair: float = param(4e16, "move penalty on Q_air [(s/m^3)^2]", lo=0.0, hi=BIG)
    # --- tracking objective ------------------------------------------------------------------------
    d50_target_m: float = param(500e-6, "d50 target of the tracking objective [m]", lo=1e-6, hi=1e-2)
    # 1e10 1/m^2: a 10 um d50 error costs 1e10 * (1e-5)^2 = 1 per step, what the economic terms cost at
    # the nominal point (gamma_mtm * mdot_TM = 1e2 * 1e-2 kg/s = 1, gamma_mpm * mdot_PM = 0.33, and
    # 10 um of d50 under the economic weight gamma_d50 = 1e5 1/m is 1 as well); so the target wins
    # over the flow terms beyond a few um of error and the flows still settle where it is met cheaply
    gamma_track_d50: float = param(1e10, "tracking weight on (d50 - d50_target_m)^2 [1/m^2]", lo=0.0, hi=BIG)
    rho_pm_kgm3: float = param(1000.0, "process medium density [kg/m^3]", lo=1.0, hi=1e5)
    rho_tm_kgm3: float = param(1000.0, "tempering medium density [kg/m^3]", lo=1.0, hi=1e5)
    # --- constraints -----------------------------------------------------------------------------
    d90_max_m: float = param(D90_MAX_M, "soft upper bound on d90 [m]", lo=1e-6, hi=1e-2)
    slack_penalty: float = param(1e7, "L1 penalty per metre of d90 violation, per scenario and step [1/m]",
                                 lo=0.0, hi=BIG)
    # the input box: the operating window
    q_pm_min_m3s: float = param(FLOW_WINDOW_M3S["q_pm_m3s"][0], "lower bound of Q_PM [m^3/s]", lo=0.0, hi=1e-3)
    q_pm_max_m3s: float = param(FLOW_WINDOW_M3S["q_pm_m3s"][1], "upper bound of Q_PM [m^3/s]", lo=0.0, hi=1e-3)
    q_tm_min_m3s: float = param(FLOW_WINDOW_M3S["q_tm_m3s"][0], "lower bound of Q_TM [m^3/s]", lo=0.0, hi=1e-3)
    q_tm_max_m3s: float = param(FLOW_WINDOW_M3S["q_tm_m3s"][1], "upper bound of Q_TM [m^3/s]", lo=0.0, hi=1e-3)
    q_air_min_m3s: float = param(FLOW_WINDOW_M3S["q_air_m3s"][0], "lower bound of Q_air [m^3/s]", lo=0.0, hi=1e-3)
    q_air_max_m3s: float = param(FLOW_WINDOW_M3S["q_air_m3s"][1], "upper bound of Q_air [m^3/s]", lo=0.0, hi=1e-3)
    # --- safe input (used when neither a solve nor a previous plan is available) -------------
    safe_q_pm_m3s: float = param(NOMINAL_FLOWS_M3S["q_pm_m3s"], "safe (fallback) Q_PM [m^3/s]", lo=0.0, hi=1e-3)
    safe_q_tm_m3s: float = param(NOMINAL_FLOWS_M3S["q_tm_m3s"], "safe (fallback) Q_TM [m^3/s]", lo=0.0, hi=1e-3)
    safe_q_air_m3s: float = param(NOMINAL_FLOWS_M3S["q_air_m3s"], "safe (fallback) Q_air [m^3/s]",
                                  lo=0.0, hi=1e-3)
    # --- solver ----------------------------------------------------------------------------------
    solver: str = param("sqp", "NLP solver (sqp: the condensed SQP for this problem, Ipopt its fallback; "
                        "ipopt; sqpmethod: CasADi's with qrqp; fatrop: on shooting 'chain')", choices=SOLVERS)
    sqp_max_iter: int = param(30, "condensed SQP: iterations per solve before the Ipopt fallback", lo=1, hi=1000)
    sqp_tol: float = param(1e-4, "condensed SQP: converged when no scaled flow moves more than this in a step "
                           "(the step is taken; the next would be about its square)", lo=1e-14, hi=1e-2)
    # multiple: outputs of every (branch, step) as variables (with structured_derivatives the
    # fastest, measured); lifted: also the first-layer pre-activations (block-diagonal Hessian,
    # larger KKT); single: inputs only; chain: multiple shooting with the branches stacked and the
    # lags as states, one stage-wise chain (sfc_mpc_node.mpc.chain; fatrop's layout; slower, measured)
    shooting: str = param("multiple", "transcription", choices=SHOOTING)
    hessian: str = param("exact", "Hessian of the Lagrangian", choices=HESSIANS)
    structured_derivatives: bool = param(
        True, "multiple shooting with ipopt: exact Jacobian / Hessian assembled from the network structure")
    expand: bool = param(True, "expand the MX NLP to one SX graph (fast evaluation, slower build)")
    jit: bool = param(False, "compile the NLP functions with gcc (casadi jit)")
    # every function of a solve as C generated by CasADi, compiled once and cached by content
    # (sfc_mpc_node.mpc.codegen; without a working compiler: the virtual machine, one warning line).
    # Off: measured no faster than the virtual machine here (docs/mpc_performance.md)
    codegen: bool = param(False, "the NLP's functions as generated C (gcc, cached by content), else the "
                          "CasADi virtual machine")
    tol: float = param(1e-6, "solver tolerance", lo=1e-12, hi=1.0)
    acceptable_tol: float = param(1e-4, "ipopt acceptable tolerance", lo=1e-12, hi=1.0)
    max_iter: int = param(200, "solver iterations per solve", lo=0, hi=100000)
    mu_strategy: str = param("adaptive", "ipopt barrier parameter update (adaptive: fewer iterations)",
                             choices=MU_STRATEGIES)
    warm_start: bool = param(True, "start from the shifted previous solution")
    warm_start_duals: bool = param(True, "also warm-start the multipliers (ipopt warm_start_init_point)")
    deadline_s: float = param(5.0, "wall-clock limit per solve [s] (ipopt max_wall_time; later = fallback); "
                              "0: none", lo=0.0, hi=3600.0)
    output_scale: Optional[Dict[str, Tuple[float, float]]] = param(
        None, "output name -> (offset, scale) of the scaled output variables", ros=False)
    extra_solver_options: Dict[str, Any] = param({}, "further nlpsol options ('ipopt.x': ipopt's x)", ros=False)

    # ------------------------------------------------------------------------------------------
    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Normalise (integral floats of integer fields, 'all', tuples) and check every field
        against its parameter range / choices and the cross-field rules; ValueError names them."""
        for name in ("horizon", "robust_horizon", "max_iter", "sqp_max_iter"):
            v = getattr(self, name)
            if isinstance(v, float) and v.is_integer():
                setattr(self, name, int(v))
        if self.uncertain_outputs != "all":
            outs = tuple(self.uncertain_outputs)
            if "all" in outs:
                if len(outs) != 1:
                    raise ValueError(f"MpcConfig.uncertain_outputs: 'all' stands alone, got {list(outs)}")
                outs = "all"
            self.uncertain_outputs = outs
        if self.m_bll is not None:
            self.m_bll = float(self.m_bll)
            if not self.m_bll >= 0:
                raise ValueError(f"MpcConfig.m_bll: must be >= 0, or None (-1 as a parameter) for the "
                                 f"artifact's m, got {self.m_bll!r}")
        problems = [p for p in (check_value(s, self._parameter_value(s.name)) for s in param_specs(type(self)))
                    if p]
        if problems:
            raise ValueError("MpcConfig: " + "; ".join(problems))
        if self.solver == "fatrop" and self.shooting != "chain":
            raise ValueError(f"MpcConfig.solver: fatrop needs shooting 'chain' (one stage-wise chain), "
                             f"got shooting {self.shooting!r}")
        lo, hi = self.bounds()
        for i, n in enumerate(DECISION_NAMES):
            if not (0 <= lo[i] < hi[i]):
                raise ValueError(f"MpcConfig: bounds of {n} must satisfy 0 <= min < max, "
                                 f"got [{lo[i]}, {hi[i]}]")
        safe = self.safe_input()
        for i, n in enumerate(DECISION_NAMES):
            if not (lo[i] <= safe[i] <= hi[i]):
                raise ValueError(f"MpcConfig: safe input {n}={safe[i]} outside [{lo[i]}, {hi[i]}]")

    def _parameter_value(self, name: str):
        """A field's value as its node parameter holds it (lists, -1 for m_bll None)."""
        v = getattr(self, name)
        if name == "m_bll" and v is None:
            return -1.0
        if name == "uncertain_outputs":
            return ["all"] if v == "all" else list(v)
        return v

    def bounds(self):
        """(lower, upper) of the decided flows in NARX order (q_pm, q_tm, q_air) [m^3/s]."""
        return ((self.q_pm_min_m3s, self.q_tm_min_m3s, self.q_air_min_m3s),
                (self.q_pm_max_m3s, self.q_tm_max_m3s, self.q_air_max_m3s))

    def safe_input(self):
        return (self.safe_q_pm_m3s, self.safe_q_tm_m3s, self.safe_q_air_m3s)

    def replace(self, **kw) -> "MpcConfig":
        return dataclasses.replace(self, **kw)

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "MpcConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"MpcConfig: unknown keys {unknown}; known: {sorted(names)}")
        return cls(**d)

    def to_dict(self) -> Dict[str, Any]:
        return dataclasses.asdict(self)
