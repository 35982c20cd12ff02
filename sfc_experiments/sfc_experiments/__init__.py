"""sfc_experiments: the experiment layer of sfc (a plain Python package, not a ROS package).

::

    from sfc_experiments import RunRequest, run_experiment
    result = run_experiment(RunRequest(scenario="case_study_1", model="nn", control_steps=6, domain_id=42))
    result.verdict.accepted, result.verdict.reason, result.verdict.exit_code   # sfc_experiments.exits.Exit
    result.kpis, result.bag, result.wall_s, result.exit_codes

* :mod:`.request`: :class:`RunRequest` (typed: scenario, model, steps, seed, MPC solver, runner
  "graph" or "inprocess", ...) and :class:`RunResult` (bag, wall time, node exit codes, KPIs, verdict);
* :mod:`.api`: :func:`run_experiment`, the scenario as run (:func:`scenario_of`: the MPC's
  deadline off in lockstep unless the scenario sets one), the request's checks (ConfigError);
* :mod:`.verdict`: the one :class:`Verdict` of a run and :func:`judge`, which computes it;
* :mod:`.exits`: the exit codes and what they mean (README's table);
* :mod:`.errors`: :class:`ConfigError`, for what a user wrote wrong;
* :mod:`.kpi` (control KPIs, Table 2), :mod:`.completeness` (every step in the bag), :mod:`.alarms`
  (authority alarms in the bag), :mod:`.authenticated` (the bag read through the producers' keys),
  :mod:`.figures` (the case-study figure), :mod:`.inprocess` (the loop's ROS-free logic in one process),
  :mod:`.tracking` (the open- vs closed-loop tracking experiment's d50 errors and figure).

The CLI (``sfc_cli``: ``sfc run``, ``sfc sweep``, ``sfc analyze``) parses arguments, builds
requests, calls this API and maps verdicts to exit codes; case study 2's tasks call it directly.
"""
from .api import NO_DEADLINE_S, check_request, model_kinds, run_experiment, scenario_of
from .errors import ConfigError
from .exits import Exit
from .request import RunRequest, RunResult
from .verdict import Verdict, judge

__all__ = ["ConfigError", "Exit", "NO_DEADLINE_S", "RunRequest", "RunResult", "Verdict", "check_request",
           "judge", "model_kinds", "run_experiment", "scenario_of"]
