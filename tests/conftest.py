"""Shared test setup: source packages on sys.path, markers, and helpers for process-level ROS tests."""
from __future__ import annotations

import os
import signal
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
for _sub in ("sfc_contract", "sfc_ros", "sfc_plant", "sfc_estimator", "sfc_mpc_node", "sfc_training",
             "sfc_bags", "sfc_bringup", "sfc_testing", "sfc_foxglove", "sfc_experiments", "sfc_cli", "sfc_bench",
             "sfc_case_study2"):
    _path = os.path.join(ROOT, _sub)
    if _path not in sys.path:
        sys.path.insert(0, _path)

INSTALL = os.path.join(ROOT, "ros_ws", "install")


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: long-running test, excluded from the default run (make test-all)")
    config.addinivalue_line("markers", "ros: needs the built ROS 2 workspace (scripts/env.sh)")


@pytest.fixture
def ros_domain():
    """A private ROS_DOMAIN_ID for one test (sfc_ros.launcher.allocate_domain: unique on this
    machine while the test runs, so concurrent test runs cannot see each other)."""
    from sfc_ros.launcher import allocate_domain, release_domain

    domain = allocate_domain()
    yield domain
    release_domain(domain)


@pytest.fixture(scope="session")
def ros_available() -> bool:
    """Skip-free check: the ROS tests need scripts/env.sh sourced (make test does it)."""
    try:
        import rclpy  # noqa: F401

        import sfc_interfaces.msg  # noqa: F401
    except ImportError as exc:  # pragma: no cover - environment problem, fail loudly
        pytest.fail(f"ROS 2 environment not available ({exc}); run the tests through 'make test'")
    return True


def _ros2_cli_env():
    """(changed environment variables, None) for the real ROS 2 command line, or (None, why not)."""
    import shutil
    import subprocess

    env_sh = os.path.join(ROOT, ".ros2cli", "env.sh")
    if os.path.isfile(env_sh):
        out = subprocess.run(["bash", "-c", 'source "$0" && env -0', env_sh], capture_output=True,
                             check=True, stdin=subprocess.DEVNULL)
        env = dict(kv.split("=", 1) for kv in out.stdout.decode().split("\0") if "=" in kv)
        where = f"{env_sh} (sourced)"
    else:
        env = dict(os.environ)
        where = "this environment"
    if shutil.which("ros2", path=env.get("PATH", "")) is None:
        return None, (f"no `ros2` in {where}: the real ROS 2 command line is neither built into "
                      ".ros2cli/ (make test builds it where its sources are available) nor on PATH "
                      "(source a ROS 2 Jazzy install)")
    probe = subprocess.run([sys.executable, "-c", "import launch_ros, ros2cli, ros2launch"], env=env,
                           capture_output=True, text=True, stdin=subprocess.DEVNULL)
    if probe.returncode != 0:
        last = (probe.stderr.strip().splitlines() or ["?"])[-1]
        return None, f"`ros2` found in {where} but launch_ros / ros2cli are not importable: {last}"
    return {k: v for k, v in env.items() if os.environ.get(k) != v and k not in ("_", "SHLVL", "PWD")}, None


@pytest.fixture(scope="session")
def ros2_cli() -> dict:
    """The environment variables (on top of this one) under which the real ROS 2 command line
    runs: ``ros2 launch / run / topic / node / param / interface``, launch_ros. From .ros2cli/env.sh
    when it is there (``make test`` builds it), else a ROS 2 install already on PATH. Skips, with
    the reason, where neither is (a plain clone without a ROS 2 install)."""
    env, why = _ros2_cli_env()
    if env is None:
        pytest.skip(why)
    return env


@pytest.fixture(scope="session")
def steady_states(tmp_path_factory):
    """``steady_states(seed)``: the path of a simulator state at steady state under the nominal
    inputs (sfc_plant.plant_core.steady_state_simulator), made once per seed and session; plant
    nodes started with it as ``initial_state`` skip the run to steady state."""
    made = {}

    def get(seed: int) -> str:
        if seed not in made:
            from sfc_plant.plant_core import steady_state_simulator
            from sfc_plant.sim import PlantInputs, PlantParams

            sim, converged = steady_state_simulator(PlantParams(), seed, PlantInputs.nominal())
            assert converged
            path = tmp_path_factory.mktemp(f"steady_{seed}") / "steady.npz"
            sim.save_state(str(path))
            made[seed] = str(path)
        return made[seed]
    return get


@pytest.fixture(autouse=True)
def _stop_signal_handlers_restored():
    """SIGINT / SIGTERM as they were before each test: a test that runs node code in this process
    (run_node's teardown ignores them) must not leave them ignored, since an ignored signal stays
    ignored in every process the later tests start."""
    stop = {signal.SIGINT, signal.SIGTERM}
    saved = {sig: signal.getsignal(sig) for sig in stop}
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, set()) & stop
    yield
    for sig, handler in saved.items():
        if signal.getsignal(sig) is not handler and handler is not None:
            signal.signal(sig, handler)
    if stop - blocked:      # nor blocked: a blocked mask is inherited by every child too
        signal.pthread_sigmask(signal.SIG_UNBLOCK, stop - blocked)
