"""Which step the plant is at, seen from outside its process: :class:`StepWatch`.

A watcher process (the node ``sfc_fault_watch``) subscribes to ``/sfc/plant/outlet`` and prints
``STEP k`` for each sample; :class:`StepWatch` reads those lines in a thread and calls
``on_step(k)`` as each new step comes, so that a fault scheduled at a plant step falls due within
milliseconds of the sample, not at the run's next poll. ``sfc run --kill`` names the watcher among
the outlet readers the plant's start-up waits for (sfc_experiments.api), so that it sees every
step; a sample the watcher missed is made up by the next one (a fault falls due at the first step
seen at or after its own).

Used by the local faults of ``sfc run --kill ROLE:STEP`` (:mod:`sfc_experiments.faults`) and, in
host A's network namespace (``prefix``), by ``sfc run --two-hosts`` (sfc_cli.two_hosts_run).
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
from typing import Callable, Mapping, Optional, Sequence

#: the watcher's node name (the graph shows it)
WATCH_NODE = "sfc_fault_watch"


def watch_steps(domain: int) -> None:
    """The watcher (run as its own process): ``STEP k`` on stdout for every /sfc/plant/outlet
    sample, until it is signalled or its parent is gone."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from sfc_contract import topics
    from sfc_interfaces.msg import OutletMeasurement
    from sfc_ros.topics import volatile

    parent = os.getppid()
    context = Context()
    rclpy.init(context=context, domain_id=int(domain), signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(WATCH_NODE, context=context, start_parameter_services=False)
    node.create_subscription(OutletMeasurement, topics.OUTLET, lambda m: print(f"STEP {m.step}", flush=True),
                             volatile(100))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        while context.ok() and os.getppid() == parent:
            executor.spin_once(timeout_sec=0.5)
    except (KeyboardInterrupt, BrokenPipeError):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)


class StepWatch:
    """The plant's latest step (``step``, -1 before the first sample) as a watcher process sees
    it; ``on_step(k)`` is called (from a reader thread) as each new step comes. ``env``: the
    watcher's environment (its ROS domain and discovery; default: ours with ``domain_id``);
    ``prefix``: a command the watcher is handed to (``ip netns exec NS``)."""

    def __init__(self, domain_id: int, on_step: Optional[Callable[[int], None]] = None,
                 env: Optional[Mapping[str, str]] = None, prefix: Sequence[str] = ()):
        self.step = -1
        self._on_step = on_step
        self._err = tempfile.TemporaryFile(mode="w+")
        if env is None:
            from sfc_ros.launcher import ros_env

            env = ros_env(int(domain_id))
        env = dict(env, PYTHONPATH=os.pathsep.join(p for p in sys.path if p and os.path.isdir(p)))
        code = "import sys\nfrom sfc_experiments import steps\nsteps.watch_steps(int(sys.argv[1]))\n"
        self.proc = subprocess.Popen([*prefix, sys.executable, "-c", code, str(int(domain_id))], env=env,
                                     stdout=subprocess.PIPE, stderr=self._err, text=True)
        self._reader = threading.Thread(target=self._read, name="sfc-step-watch", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            if line.startswith("STEP ") and int(line.split()[1]) > self.step:
                self.step = int(line.split()[1])
                if self._on_step is not None:
                    self._on_step(self.step)

    def trouble(self) -> str:
        """'' while the watcher runs, else how it ended (its exit code and last stderr line)."""
        code = self.proc.poll()
        if code is None:
            return ""
        self._err.seek(0)
        last = [ln for ln in self._err.read().splitlines() if ln.strip()][-1:]
        return f"the step watcher exited with {code}" + (f": {last[0][-300:]}" if last else "")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(timeout=5)
        self._err.close()
