"""Start sfc nodes as separate processes on a private ROS domain, and stop them cleanly.

The one process launcher of the project: ``sfc run`` / ``sfc sweep``, the benchmarks and the
topic-level tests all start nodes through :class:`Graph`. Every node is the installed executable
``<prefix>/lib/<package>/<executable>`` found on ``AMENT_PREFIX_PATH`` (what ``ros2 run`` starts),
configured with ``--ros-args [--params-file F]... [-p name:=value]...``: what runs here is what a
user runs on a full ROS 2 install. Discovery stays on this host
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) and each graph has its own ``ROS_DOMAIN_ID``.

No rclpy import at module level: only :func:`wait_for_subscribers` talks DDS.
"""
from __future__ import annotations

import fcntl
import math
import numbers
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Optional, Sequence, Tuple

#: the domain IDs handed out by :func:`allocate_domain` (tests, benchmarks, sweeps); ``sfc run``
#: uses 91 unless told otherwise, outside this range
DOMAIN_RANGE = (120, 230)
_LOCK_DIR = os.path.join(tempfile.gettempdir(), "sfc_ros_domains")
_held: dict = {}


def allocate_domain() -> int:
    """A ROS_DOMAIN_ID no other process on this machine holds right now (tests, benchmarks and
    parallel runs each take their own). The ID stays taken until :func:`release_domain` or the end
    of this process (a lock file under the temp directory, released by the kernel at exit)."""
    os.makedirs(_LOCK_DIR, exist_ok=True)
    lo, hi = DOMAIN_RANGE
    for domain in range(lo, hi + 1):
        if domain in _held:
            continue
        fh = open(os.path.join(_LOCK_DIR, f"{domain}.lock"), "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        _held[domain] = fh
        return domain
    raise RuntimeError(f"no free ROS domain ID in {lo}..{hi}: too many concurrent graphs")


def release_domain(domain: int) -> None:
    """Give an allocated domain ID back (no-op for one this process does not hold)."""
    fh = _held.pop(int(domain), None)
    if fh is not None:
        fcntl.flock(fh, fcntl.LOCK_UN)
        fh.close()


def executable(package: str, name: str) -> str:
    """Path of an installed node executable; FileNotFoundError when the workspace lacks it."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for prefix in prefixes:
        path = os.path.join(prefix, "lib", package, name)
        if os.access(path, os.X_OK):
            return path
    raise FileNotFoundError(f"executable {package}/{name} not found on AMENT_PREFIX_PATH: build the "
                            "workspace (make setup) and source scripts/env.sh")


def ros_env(domain_id: int, **extra: str) -> dict:
    """This process's environment with a private domain and discovery kept on this host."""
    if not 0 <= int(domain_id) <= 232:
        raise ValueError(f"ROS_DOMAIN_ID {domain_id} outside 0..232")
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra)
    return env


def _yaml_value(value) -> str:
    if isinstance(value, _bool_types()):
        return "true" if value else "false"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        value = float(value)
        if not math.isfinite(value):
            return {math.inf: ".inf", -math.inf: "-.inf"}.get(value, ".nan")
        return repr(value)
    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    if isinstance(value, Path):
        return _yaml_value(str(value))
    raise TypeError(f"{value!r} ({type(value).__name__}) cannot be a node parameter")


def _bool_types() -> tuple:
    """bool, and numpy's bool when numpy is loaded (a numpy.bool_ is no Python bool)."""
    np = sys.modules.get("numpy")
    return (bool, np.bool_) if np is not None else (bool,)


def _yaml_list(values) -> str:
    """A YAML flow list of one element type: ints among floats become floats (ROS arrays are
    homogeneous; ``[1, 2.5]`` would be refused), strings stay quoted strings."""
    items = list(values)
    if any(isinstance(v, numbers.Real) and not isinstance(v, numbers.Integral) for v in items) and \
            all(isinstance(v, numbers.Real) and not isinstance(v, _bool_types())
                for v in items):
        items = [float(v) for v in items]
    return "[" + ", ".join(_yaml_value(v) for v in items) + "]"


def ros_args(params: Mapping[str, object] = (), params_files: Sequence[str] = ()) -> list:
    """``--ros-args`` for parameter files and single values, each value typed as YAML reads it:
    floats keep their point (``1.0``), strings are quoted (``'1'`` stays a string), lists are
    ``[a, b]`` of those (a list mixing ints and floats is all floats). An empty list is ``[]``,
    which ROS reads as "not set" (in a parameter file as well): leave such a value out instead."""
    out = ["--ros-args"]
    for f in params_files:
        out += ["--params-file", str(f)]
    for key, value in dict(params).items():
        if isinstance(value, (list, tuple)) or type(value).__name__ == "ndarray":
            text = _yaml_list(value)
        else:
            text = _yaml_value(value)
        out += ["-p", f"{key}:={text}"]
    return out


def remap_name_args(node_name: str) -> tuple:
    """The arguments that run a node executable's node under ``node_name`` ('' = its own name)."""
    return ("--ros-args", "-r", f"__node:={node_name}") if node_name else ()


def check_node_parameters(package: str, exe: str, params: Mapping[str, object] = (),
                          params_files: Sequence[str] = (), node_name: str = "",
                          timeout_s: float = 120.0) -> Tuple[int, str]:
    """Build a node executable's node once with these parameters and tear it down without spinning
    (sfc_ros.run.CHECK_ENV), discovery off, so nothing of it is seen on any domain: (its exit
    code, its stderr). 0: the parameters are the node's; 2: a configuration error, one line
    ``<name>: configuration error: ...``. ``node_name``: run as ``-r __node:=<name>`` (the
    name a params file's node key must match). TimeoutError when it takes longer than ``timeout_s``."""
    from sfc_ros.run import CHECK_ENV

    args = remap_name_args(node_name)
    env = dict(os.environ, **{CHECK_ENV: "1", "ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF", "PYTHONUNBUFFERED": "1"})
    env.pop("ROS_LOCALHOST_ONLY", None)
    try:
        p = subprocess.run(command(package, exe, params, params_files, args), env=env, text=True,
                           stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise TimeoutError(f"{package}/{exe} took longer than {timeout_s:g} s to build its node") from None
    return p.returncode, p.stderr


def command(package: str, exe: str, params: Mapping[str, object] = (),
            params_files: Sequence[str] = (), args: Sequence[str] = ()) -> list:
    """The command line :meth:`Graph.start` runs for a node (for a one-shot ``subprocess.run``)."""
    return [executable(package, exe), *args, *ros_args(params, params_files)]


@dataclass
class NodeProcess:
    name: str
    popen: subprocess.Popen
    log_path: Optional[str]
    start_args: tuple = ()          # (command, environment, hold_signals): what Graph.restart runs again
    incarnation: int = 0            # 0 = the first process under this name, n = its n-th restart

    def alive(self) -> bool:
        return self.popen.poll() is None

    @property
    def pid(self) -> int:
        return self.popen.pid

    def send_signal(self, sig: int) -> None:
        if self.alive():
            self.popen.send_signal(sig)

    def wait(self, timeout: Optional[float] = None) -> int:
        return self.popen.wait(timeout=timeout)

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 15.0) -> int:
        """Signal, wait, kill what does not stop; the exit code."""
        self.send_signal(sig)
        try:
            return self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            return self.popen.wait()

    def output(self) -> str:
        if not self.log_path:
            return ""
        try:
            with open(self.log_path, errors="replace") as fh:
                return fh.read()
        except OSError:
            return ""

    def tail(self, n: int = 40) -> str:
        return "".join(self.output().splitlines(keepends=True)[-n:])


@dataclass
class Graph:
    """Node processes sharing one private domain; a context manager that stops them on exit.

    Logs go to ``log_dir/<name>.log`` (one file per node, stdout and stderr).
    """

    domain_id: int
    log_dir: str
    nodes: list = field(default_factory=list)

    def start(self, name: str, package: str, exe: str, params: Mapping[str, object] = (),
              params_files: Sequence[str] = (), args: Sequence[str] = (),
              env: Optional[Mapping[str, str]] = None, hold_signals: bool = False,
              prefix: Sequence[str] = ()) -> NodeProcess:
        """Start ``package/exe`` with its parameters (files first, then single values).

        env            variables on top of :func:`ros_env` (e.g. another discovery range)
        prefix         a command the node's command line is handed to, e.g.
                       ``["ip", "netns", "exec", NS]`` (it must exec the node in its own process, so
                       that the signals reach the node; sfc_cli.two_hosts)

        hold_signals   start the process with SIGINT and SIGTERM blocked: a signal that comes
                       before the node's own handling is ready (Python start-up, the entry
                       point's imports) waits instead of killing it or printing a traceback.
                       Only for executables whose main unblocks them (every node module that
                       calls ``sfc_ros.startup.guard_imports`` / ``sfc_ros.run.run_node``);
                       another program would never see a stop signal.
        """
        os.makedirs(self.log_dir, exist_ok=True)
        log_path = os.path.join(self.log_dir, f"{name}.log")
        cmd = [*prefix, *command(package, exe, params, params_files, args)]
        full_env = ros_env(self.domain_id, **dict(env or {}))
        node = NodeProcess(name, _spawn(cmd, full_env, hold_signals, log_path, "w"), log_path,
                           (cmd, full_env, hold_signals))
        self.nodes.append(node)
        return node

    def restart(self, name: str) -> NodeProcess:
        """Start the node ``name`` again, its process gone (``start``'s command, environment and
        signal hold; its log continues in the same file after a line naming the restart). It
        keeps its place in the start (and stop) order."""
        i = next(i for i, n in enumerate(self.nodes) if n.name == name)
        old = self.nodes[i]
        if old.alive():
            raise RuntimeError(f"node {name} (pid {old.pid}) is still running")
        cmd, env, hold = old.start_args
        env = dict(env, **{RESTART_ENV: str(old.incarnation + 1)})     # the node says so on /rosout
        with open(old.log_path, "a") as log:
            log.write(f"\n--- {name} restarted (incarnation {old.incarnation + 1}) after exit "
                      f"{old.popen.returncode} ---\n")
        node = NodeProcess(name, _spawn(cmd, env, hold, old.log_path, "a"), old.log_path, old.start_args,
                           old.incarnation + 1)
        self.nodes[i] = node
        return node

    def start_spec(self, node, name: Optional[str] = None, hold_signals: bool = True,
                   env: Optional[Mapping[str, str]] = None, prefix: Sequence[str] = (),
                   **extra) -> NodeProcess:
        """Start a node of a graph specification (:class:`sfc_contract.graph.NodeSpec`): its
        executable with its parameter file and single values (``extra`` on top), under ``name``
        (default its role). ``hold_signals``, ``env`` and ``prefix`` as for :meth:`start`
        (every sfc node handles held signals)."""
        # a user's controller runs under the graph's name for it (the controller_id the plant accepts)
        args = remap_name_args(node.name if getattr(node, "remap_name", False) else "")
        return self.start(name or node.role, node.package, node.executable,
                          dict(node.parameters, **extra), params_files=node.params_files, args=args,
                          env=env, hold_signals=hold_signals, prefix=prefix)

    def node(self, name: str) -> NodeProcess:
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(name)

    def stop(self, timeout_s: float = 15.0, sig: int = signal.SIGINT,
             last: Sequence[str] = ()) -> dict:
        """Signal every live node (reverse start order), then wait; kill what does not stop.
        The nodes named in ``last`` (a recorder) are signalled only once the others have exited,
        so that they still receive what the others send until the end. Returns the exit code of
        each node by name."""
        codes = {}
        first = [n for n in self.nodes if n.name not in last]
        later = [n for n in self.nodes if n.name in last]
        deadline = time.monotonic() + timeout_s
        for group in (first, later):
            for node in reversed(group):
                node.send_signal(sig)
            for node in group:
                try:
                    codes[node.name] = node.popen.wait(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    node.popen.kill()
                    codes[node.name] = node.popen.wait()
            deadline = max(deadline, time.monotonic() + timeout_s / 2)
        return {n.name: codes[n.name] for n in self.nodes}

    def __enter__(self) -> "Graph":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


#: the environment variable a restarted node finds its incarnation in (sfc_ros.run.run_node logs it)
RESTART_ENV = "SFC_RESTART_INCARNATION"


def _spawn(cmd, env, hold_signals: bool, log_path: str, mode: str) -> subprocess.Popen:
    with open(log_path, mode) as log:
        return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True,
                                preexec_fn=_hold_stop_signals if hold_signals else default_stop_signals)


def default_stop_signals() -> None:
    """In the child before exec (``subprocess.Popen(preexec_fn=...)``): SIGINT and SIGTERM at their
    default actions. An ignored signal stays ignored across exec, and a launcher started in the
    background of a non-interactive shell (``sfc run &`` in a script, a CI job run with ``&``) or
    from a process that ignores them would otherwise start nodes that no Ctrl-C, ``ros2 launch`` or
    ``Graph.stop`` can stop gracefully (a Python program started with SIGINT ignored never raises
    KeyboardInterrupt). Tests that signal a process they start themselves use it too."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})   # nor blocked


def _hold_stop_signals() -> None:
    """In the child before exec: SIGINT and SIGTERM at their defaults and blocked (the mask
    survives exec; the node's startup guard unblocks them)."""
    default_stop_signals()
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})


def wait_for_subscribers(domain_id: int, wanted: Mapping[str, int], timeout_s: float,
                         discovery_range: str = "LOCALHOST") -> dict:
    """Block until each topic has at least the wanted number of subscribers on ``domain_id``.

    Used before the plant starts, so that the recorder is subscribed to topics whose publishers
    already exist (e.g. /sfc/mpc/diagnostics) and no message of a short run is lost to discovery.
    Returns the last counts; raises TimeoutError naming the topics still short.
    ``discovery_range``: ROS_AUTOMATIC_DISCOVERY_RANGE of the probe (SUBNET for a probe in one of
    sfc_cli.two_hosts' namespaces).
    """
    # discovery on this host (read when the context starts); the domain is the context's own, so
    # this process's environment keeps its ROS_DOMAIN_ID
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = discovery_range
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    context = Context()
    rclpy.init(context=context, domain_id=int(domain_id),
               signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("sfc_launcher_probe", context=context)
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            counts = {t: node.count_subscribers(t) for t in wanted}
            if all(counts[t] >= n for t, n in wanted.items()):
                return counts
            if time.monotonic() > deadline:
                short = {t: f"{counts[t]}/{n}" for t, n in wanted.items() if counts[t] < n}
                raise TimeoutError(f"subscribers not up after {timeout_s} s: {short}")
            time.sleep(0.05)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
