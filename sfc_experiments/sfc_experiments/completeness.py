"""Is a closed-loop run's bag complete? Every control step's messages, checked by step number.

A lockstep run of ``max_steps`` N publishes the plant's outlet y_k and the estimator's NARX state
for k = 0..N, the controller's setpoint (source mpc or fallback) and the plant's applied setpoint
for k = 0..N-1 (the answer to y_N comes after the plant's last step and is not required; nor is
the controller's setpoint of a step the plant reports as held, i.e. a lockstep miss: there was no
answer to record). A kind is complete when every one of its steps is in the bag (duplicates do not
matter). The controller's setpoint of step k is the /sfc/setpoint message of step k (source mpc or
fallback) with the flows the plant applied at step k: a foreign publisher faking the source or the
step (a rogue flood) cannot stand in for a lost answer. ``sfc run`` refuses to compute KPIs from an
incomplete bag (exit code 3, :meth:`Completeness.lines`) unless ``--allow-incomplete``, which
marks the KPIs (:meth:`Completeness.mark`: ``complete`` false and the missing counts).

A restart's cost (:func:`check_bag` with ``restarts``, role -> how many times ``sfc run``
restarted it): while the MPC is away no step gets its diagnostics, while the estimator is away no
step gets its NARX state, and the plant holds those steps. For a restarted role, the steps without
its output are its restart gaps (maximal runs of consecutive steps). When there are at most as many
gaps as restarts, they are the restarts' cost: the missing NARX states there are excused (not
missing) and the held steps there are counted apart (``restart_held``: the verdict names them and
accepts them). More gaps than restarts: none is excused (a gap without a restart is a fault of
another kind).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Mapping, Optional, Tuple

from sfc_contract import topics

#: kind -> (topic, last step checked relative to max_steps: 0 = N, -1 = N-1)
KINDS = {
    "outlet": (topics.OUTLET, 0),
    "narx_state": (topics.NARX_STATE, 0),
    "setpoint": (topics.SETPOINT, -1),
    "applied_setpoint": (topics.APPLIED_SETPOINT, -1),
}
#: the setpoint sources that answer a step (the controller's; a manual or foreign one does not)
CONTROLLER_SOURCES = ("mpc", "fallback")
#: how many missing steps a line names
FIRST_N = 8
#: role -> (the kind of :func:`steps_in_bag` whose steps show it answered, the last step it answers
#: relative to max_steps): the MPC's diagnostics (a user's controller publishes them too), the
#: estimator's NARX states
RESTART_OUTPUTS = {"mpc": ("mpc_diagnostics", -1), "controller": ("mpc_diagnostics", -1),
                   "estimator": ("narx_state", 0)}


@dataclass
class Completeness:
    """What the bag holds of a run of ``max_steps`` steps."""

    bag: str
    max_steps: int
    expected: Dict[str, int] = field(default_factory=dict)     # kind -> steps expected
    missing: Dict[str, List[int]] = field(default_factory=dict)  # kind -> missing steps (sorted)
    bag_problem: str = ""                                       # truncated bag: where it ends
    restart_gaps: Dict[str, List[Tuple[int, int]]] = field(default_factory=dict)  # role -> (first, last) excused
    restart_held: List[int] = field(default_factory=list)       # held steps inside the excused gaps

    @property
    def complete(self) -> bool:
        return not any(self.missing.values())

    def missing_counts(self) -> Dict[str, int]:
        return {k: len(v) for k, v in self.missing.items() if v}

    def lines(self) -> List[str]:
        """One line per incomplete kind: the topic, how many steps are missing, the first ones."""
        out = []
        for kind, steps in self.missing.items():
            if not steps:
                continue
            topic = KINDS[kind][0]
            first = ", ".join(str(s) for s in steps[:FIRST_N]) + (", ..." if len(steps) > FIRST_N
                                                                  else "")
            out.append(f"{self.bag}: {kind} ({topic}): {len(steps)} of {self.expected[kind]} "
                       f"steps missing, first {first}")
        if out and self.bag_problem:
            out.append(f"{self.bag}: the bag is truncated ({self.bag_problem})")
        return out

    def restart_lines(self) -> List[str]:
        """One line per restarted role: the steps it did not answer and how many were held."""
        out = []
        for role, gaps in self.restart_gaps.items():
            steps = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in gaps)
            out.append(f"{role} away for step(s) {steps}" if gaps else f"{role}: answered every step")
        return out

    def to_dict(self) -> dict:
        return {"complete": self.complete, "max_steps": self.max_steps,
                "missing": self.missing_counts(),
                "first_missing": {k: v[:FIRST_N] for k, v in self.missing.items() if v},
                "restart_gaps": {r: [list(g) for g in gs] for r, gs in self.restart_gaps.items()},
                "restart_held_steps": len(self.restart_held)}

    def mark(self, kpis: dict) -> dict:
        """The KPIs marked with this check: ``complete`` (bag finalised and every step present),
        ``missing`` (kind -> count) and ``first_missing``."""
        kpis["complete"] = bool(kpis.get("complete", True)) and self.complete
        kpis["missing"] = self.missing_counts()
        kpis["restart_held_steps"] = len(self.restart_held)
        if not self.complete:
            kpis["first_missing"] = self.to_dict()["first_missing"]
        return kpis

    def table_lines(self) -> List[str]:
        """Lines under the KPI table of an incomplete run."""
        if self.complete:
            return []
        counts = ", ".join(f"{k} {n}" for k, n in self.missing_counts().items())
        return [f"INCOMPLETE run (KPIs from a partial bag): missing steps: {counts}"]


def steps_in_bag(bag, keyring_file: str = "") -> Tuple[Dict[str, set], object]:
    """(kind -> the step numbers of its messages in the bag, the controller's setpoints only, and
    "held" -> the steps the plant reports as held; the bag's reader). ``keyring_file``: only the
    samples that verify count (sfc_experiments.authenticated: a forged sample cannot fill a lost step)."""
    from sfc_bags.reader import open_bag
    from sfc_experiments.authenticated import bag_filter

    keep = bag_filter(keyring_file)
    reader = open_bag(bag)
    by_topic = {topic: kind for kind, (topic, _) in KINDS.items()}
    by_topic[topics.MPC_DIAGNOSTICS] = "mpc_diagnostics"
    present = {kind: set() for kind in KINDS}
    present["held"] = set()
    present["mpc_diagnostics"] = set()
    applied: Dict[int, tuple] = {}
    commanded: Dict[int, set] = {}
    wanted = [t for t in by_topic if t in reader.topics]
    for raw, msg in reader.decoded(wanted):
        if keep is not None and not keep(raw.topic, msg):
            continue
        kind = by_topic[raw.topic]
        step = int(msg.step)
        if kind == "setpoint":
            if getattr(msg, "source", "") in CONTROLLER_SOURCES:
                commanded.setdefault(step, set()).add(_flows(msg))
            continue
        if kind == "applied_setpoint":
            applied[step] = _flows(msg)
            if getattr(msg, "held", False):
                present["held"].add(step)
        present[kind].add(step)
    # a controller setpoint counts for its step if it carries the flows the plant applied then
    # (any controller-source one when the applied setpoint itself is missing)
    present["setpoint"] = {k for k, flows in commanded.items()
                           if k not in applied or applied[k] in flows}
    return present, reader


def _flows(msg) -> tuple:
    return (float(msg.q_pm_m3s), float(msg.q_air_m3s), float(msg.q_tm_m3s))


def check_bag(bag, max_steps: int, keyring_file: str = "",
              restarts: Optional[Mapping[str, int]] = None) -> Completeness:
    """The completeness of ``bag`` for a lockstep run of ``max_steps`` steps (see the module
    docstring; ``keyring_file``: of the authenticated samples, :func:`steps_in_bag`; ``restarts``:
    role -> how many times it was restarted, whose gaps are excused). Raises
    sfc_bags.reader.BagError for an unreadable bag."""
    present, reader = steps_in_bag(bag, keyring_file)
    result = Completeness(str(bag), int(max_steps), bag_problem=reader.problem or "")
    excused: set = set()
    for role, count in sorted(dict(restarts or {}).items()):
        if role not in RESTART_OUTPUTS or count <= 0:
            continue
        kind, last = RESTART_OUTPUTS[role]
        answered = present[kind]
        gaps = _gaps([k for k in range(0, int(max_steps) + last + 1) if k not in answered])
        if answered and len(gaps) <= count:       # a role that never answered: no restart's gap
            result.restart_gaps[role] = gaps
            excused.update(k for a, b in gaps for k in range(a, b + 1))
    result.restart_held = sorted(present["held"] & excused)
    estimator_away = {k for a, b in result.restart_gaps.get("estimator", ()) for k in range(a, b + 1)}
    for kind, (_topic, last) in KINDS.items():
        expected = [k for k in range(0, int(max_steps) + last + 1)
                    if (kind != "setpoint" or k not in present["held"])
                    and (kind != "narx_state" or k not in estimator_away)]
        result.expected[kind] = len(expected)
        result.missing[kind] = [k for k in expected if k not in present[kind]]
    return result


def _gaps(steps: List[int]) -> List[Tuple[int, int]]:
    """Maximal runs of consecutive steps, as (first, last)."""
    out: List[Tuple[int, int]] = []
    for k in steps:
        if out and k == out[-1][1] + 1:
            out[-1] = (out[-1][0], k)
        else:
            out.append((k, k))
    return out


# ------------------------------------------------------------------- sfc run's other faults
def prepare_run_output(bag: str, record: bool = True) -> str:
    """Before a run: the bag directory must not exist (unless ``record`` is false: no bag is
    written there); its parent and the log directory ``<bag>.logs`` are created. Returns the log
    directory. FileExistsError, or OutputError (one line naming the path: read-only, full, a file
    in the way)."""
    import os

    from sfc_contract.outputs import OutputError, check_new_file

    if record and os.path.lexists(bag):
        raise FileExistsError(f"{bag} exists: choose another --out")
    log_dir = bag + ".logs"
    if record:
        check_new_file(bag)                  # the parent: a writable directory
    try:
        os.makedirs(log_dir, exist_ok=True)
    except OSError as exc:
        raise OutputError(exc.filename or log_dir, f"cannot create ({exc.strerror or exc})",
                          exc.errno) from None
    return log_dir


def node_failure(node) -> Exception:
    """The error for a node that died during a run: for the recorder's file-system failure (exit
    code 2: its one line names the bag and the problem) an OutputError, else a RuntimeError with
    the end of the node's log."""
    from sfc_contract.outputs import OutputError

    rc = node.popen.returncode
    if node.name == "recorder" and rc == 2:
        lines = [ln for ln in node.output().splitlines() if ln.startswith("sfc_recorder: ")]
        if lines:
            return OutputError("recorder", lines[0][len("sfc_recorder: "):])
    return RuntimeError(f"node {node.name} died (exit {rc}):\n{node.tail()}")
