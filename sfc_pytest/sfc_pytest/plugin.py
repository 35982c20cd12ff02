"""The pytest plugin of sfc: topic-level tests of your own controller against the emulated plant.

Installed with sfc (the ``pytest11`` entry point of the sfc-pytest distribution, which scripts/setup.sh
installs into the venv): with the sfc environment sourced
(``source scripts/env.sh``, and your own workspace's ``install/setup.bash``), any pytest run sees
two fixtures, no conftest needed:

``sfc_graph(controller="pid", steps=40, scenario="case_study_1", seed=None, **request)``
    Runs the closed loop as ``sfc run`` does -- the plant, the estimator, the recorder and the
    controller as separate processes, on a ROS domain of their own, discovery on this host only --
    for ``steps`` control steps of the scenario, and returns the
    :class:`sfc_experiments.RunResult`: ``.verdict`` (``.ok``, ``.reasons``), ``.kpis`` (Table 2's
    figures), ``.bag`` (the MCAP bag, under pytest's tmp_path), ``.logs``. ``controller``: a
    surrogate kind (the MPC on it: nn, cqr, bll), ``"pid"`` (the example) or
    ``"PACKAGE/EXECUTABLE"`` (your controller, built on sfc_ros.controller.ControllerNode).
    Further keywords are :class:`sfc_experiments.RunRequest` fields (``controller_params_file``,
    ``warmup_steps``, ``d90_max_m``, ``faults``, ...).

``sfc_plant(steps=10, scenario="case_study_1", controller_name="sfc_controller", authority=False, **parameters)``
    Starts the plant alone (lockstep: it waits for the setpoint of every step) on a private domain
    and points this test process at that domain (``ROS_DOMAIN_ID``, discovery on this host), so an
    ``rclpy.init()`` in the test talks to it. Returns a :class:`PlantHandle`: ``domain_id``,
    ``controller_name`` (the node name whose setpoints it applies), ``key_file`` (with
    ``authority=True``: sign with it, sfc_contract.authority), ``wait(timeout)`` (its exit code: 0
    after its last step, 4 when its controller was lost), ``output()`` (its log).

Example (a file in your own repository)::

    def test_pid_keeps_d90(sfc_graph):
        assert sfc_graph(controller="pid", steps=40).verdict.ok
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Optional

import pytest

#: the plant's wait for the first setpoint publisher and outlet reader of a hand-driven test [s]
PLANT_STARTUP_TIMEOUT_S = 60.0


def pytest_configure(config) -> None:
    config.addinivalue_line("markers", "sfc_graph: a test that runs the sfc node graph (real processes)")


@pytest.fixture
def sfc_graph(tmp_path):
    """Run the closed loop with a controller and return its RunResult (see the module docstring)."""
    runs = []

    def run(controller: str = "pid", steps: int = 40, scenario: str = "case_study_1", seed: Optional[int] = None,
            **request: Any):
        from sfc_experiments import RunRequest, model_kinds, run_experiment
        from sfc_ros.launcher import allocate_domain, release_domain

        is_mpc = controller in model_kinds()
        out = tmp_path / f"sfc_run_{len(runs)}"
        domain = allocate_domain()
        try:
            values = dict(scenario=scenario, model=controller if is_mpc else "cqr",
                          controller="" if is_mpc else controller, control_steps=int(steps), seed=seed,
                          out=str(out), domain_id=domain, quiet=True, timeout_s=1800.0)
            values.update(request)
            result = run_experiment(RunRequest(**values))
        finally:
            release_domain(domain)
        runs.append(result)
        return result

    return run


@dataclass
class PlantHandle:
    """The plant of :func:`sfc_plant` (see the module docstring)."""

    domain_id: int
    controller_name: str
    key_file: str
    process: Any
    log_dir: str

    def wait(self, timeout: float = 300.0) -> int:
        return self.process.wait(timeout=timeout)

    def alive(self) -> bool:
        return self.process.alive()

    def output(self) -> str:
        return self.process.output()


@pytest.fixture
def sfc_plant(tmp_path, monkeypatch):
    """Start the plant alone on a private domain (see the module docstring)."""
    from sfc_ros.launcher import Graph, allocate_domain, release_domain

    graphs = []
    domains = []

    def start(steps: int = 10, scenario: str = "case_study_1", controller_name: str = "sfc_controller",
              authority: bool = False, **parameters: Any) -> PlantHandle:
        from sfc_contract.authority import fresh_key_file
        from sfc_contract.graph import config_file
        from sfc_contract.scenario import load_scenario

        sc = load_scenario(scenario).with_overrides(control_steps=int(steps))
        domain = allocate_domain()
        domains.append(domain)
        log_dir = str(tmp_path / f"sfc_plant_{len(graphs)}")
        os.makedirs(log_dir, exist_ok=True)
        key = fresh_key_file(os.path.join(log_dir, "authority.key")) if authority else ""
        values = dict(sc.plant_parameters(), authority_controller=controller_name, authority_key_file=key,
                      startup_min_outlet_subscribers=1, startup_min_setpoint_publishers=1,
                      startup_timeout_s=PLANT_STARTUP_TIMEOUT_S)
        values.update(parameters)
        graph = Graph(domain, log_dir)
        graphs.append(graph)
        process = graph.start("plant", "sfc_plant", "plant_node", values, params_files=[config_file("plant")],
                              hold_signals=True)
        # this test's own rclpy joins the plant's domain, discovery on this host only
        monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
        monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
        return PlantHandle(domain, controller_name, key, process, log_dir)

    yield start
    for graph in graphs:
        graph.stop()
    for domain in domains:
        release_domain(domain)
