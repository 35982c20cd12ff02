"""The main loop every sfc node executable shares.

``run_node`` initialises rclpy, builds the node, and spins it until Ctrl-C / SIGTERM / an
external shutdown (exit 0; also when the signal comes while the node is still being built).  A
configuration error while building the node gives one line
``<name>: configuration error: <problem>`` on stderr and exit code 2, without traceback.
Whatever happens, the executor is shut down, the node destroyed and rclpy shut down.

Signals (SIGINT and SIGTERM alike; rclpy's own handlers are not installed):

* while rclpy starts and the node is built (which can take seconds: a steady state, an NLP), the
  first signal interrupts the construction (exit 0, nothing to tear down);
* while the node spins, a signal only asks the loop to stop: the callback running (a solve, a
  chunk being written) finishes with the ROS context still valid, then the loop ends within one
  0.1 s slice;
* once the teardown has begun (``on_exit``, ``destroy_node``, rclpy shutdown), further signals
  are counted and ignored, so a second Ctrl-C or ``ros2 launch``'s repeated SIGINT/SIGTERM cannot
  leave a half-written file or a traceback. One line on stderr says how many were ignored.

Before the node is destroyed, its reliable publishers wait (``ACK_WAIT_S`` in all) until their
subscribers have acknowledged every sample: a sample a subscriber (the recorder) is still
recovering after a stall would be gone with the writer.

With ``SFC_CHECK_PARAMETERS=1`` in its environment (:data:`CHECK_ENV`) a node is built, its
parameters checked as above (an unknown name, a bad value: one line, exit 2), and torn down
without spinning (exit 0): ``sfc run --controller`` checks a user's controller and its parameter
file so before anything of the run starts (sfc_ros.launcher.check_node_parameters).

:func:`guard_imports` covers the time before ``run_node`` (the node module's heavy imports).
"""
from __future__ import annotations

import faulthandler
import os
import signal
import sys
import threading
from typing import Callable, Optional

import rclpy
import rclpy.exceptions
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from sfc_ros.params import lock_parameters, params_files, refuse_unknown_parameters

from .internals import rcl_error
from .startup import STOP_SIGNALS, ignore_stop_signals

#: rclpy's exceptions for a parameter value the user gave that does not fit its declaration (type,
#: range): a configuration error (one line, exit 2) whatever the node's ``config_errors``
USER_PARAMETER_ERRORS = (rclpy.exceptions.InvalidParameterException,
                         rclpy.exceptions.InvalidParameterTypeException,
                         rclpy.exceptions.InvalidParameterValueException,
                         rclpy.exceptions.ParameterUninitializedException)
#: longest wall time a node's teardown waits for its subscribers to acknowledge what it published
#: (a lost sample is resent at the writer's next heartbeat: Fast DDS sends one every 3 s). 10 s,
#: three heartbeats, a margin for a subscriber behind a flood on a loaded machine (4 s before).
#: Only a subscriber that does not acknowledge costs the wait.
ACK_WAIT_S = 10.0
#: the environment variable that makes a node executable only build and check itself (above)
CHECK_ENV = "SFC_CHECK_PARAMETERS"


class _Signals:
    """SIGINT / SIGTERM policy over the node's life: ``phase`` is "build" (the first signal raises
    KeyboardInterrupt), "spin" (a signal sets ``stop_requested``), "body" (like build: a node
    doing its own work loop is interrupted) or "teardown" (counted, ignored)."""

    def __init__(self):
        self.phase = "build"
        self.received = 0
        self.during_teardown = 0
        self._previous: dict = {}
        self._previous_unraisable = None
        self.installed = False

    @property
    def stop_requested(self) -> bool:
        return self.received > 0

    def install(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return                      # signal handlers belong to the main thread
        for sig in STOP_SIGNALS:
            self._previous[sig] = signal.signal(sig, self._handle)
        self._previous_unraisable = sys.unraisablehook
        sys.unraisablehook = self._unraisable
        self.installed = True
        # a launcher may start the process with the signals blocked until here (see
        # sfc_ros.launcher.Graph.start(hold_signals=True)): what arrived meanwhile comes now
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        self._previous.clear()
        if self._previous_unraisable is not None:
            sys.unraisablehook = self._previous_unraisable
            self._previous_unraisable = None

    def _unraisable(self, unraisable) -> None:
        """The KeyboardInterrupt ``_handle`` raised can land in code whose exceptions Python only
        reports (a ctypes callback: numba's LLVM object cache while it compiles, a ``__del__``):
        it is lost there, and its report is a traceback. The stop itself is not lost:
        ``stop_requested`` is set, so the node is never spun (or its body never run) and the
        process ends with 0 once the construction returns. Only that report is silenced; every
        other unraisable exception goes to the previous hook."""
        if isinstance(unraisable.exc_value, KeyboardInterrupt) and self.stop_requested:
            return
        (self._previous_unraisable or sys.__unraisablehook__)(unraisable)

    def _handle(self, signum, frame) -> None:
        if self.phase == "teardown":
            self.during_teardown += 1
            return
        self.received += 1
        if self.received == 1 and self.phase in ("build", "body"):
            raise KeyboardInterrupt


def run_node(node_factory: Callable[[], "rclpy.node.Node"], name_for_errors: str, args=None,
             executor=None, *, hard_exit: bool = False, **kwargs) -> int:
    """Run one node (see ``_run``); returns the process exit code.

    hard_exit      for executables only: once the node is torn down cleanly (files finalised,
                   node destroyed, rclpy shut down), flush stdio and leave with ``os._exit`` so
                   the middleware's static destructors at interpreter exit cannot turn a clean
                   stop into a crash (seen rarely with Fast DDS: SIGSEGV after a clean SIGINT).
                   faulthandler is on, so a crash before that point still prints a stack.
    """
    faulthandler.enable()
    sig = _Signals()
    try:
        sig.install()               # a signal held back by the launcher may come right here
        rc = _run(node_factory, name_for_errors, args, executor, signals=sig, **kwargs)
    except KeyboardInterrupt:
        rc = 0
    finally:
        sig.phase = "teardown"
    if sig.during_teardown:
        print(f"{name_for_errors}: {sig.during_teardown} further signal(s) ignored while shutting "
              "down", file=sys.stderr)
    if hard_exit:
        ignore_stop_signals()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    sig.restore()
    return rc


def _run(node_factory, name_for_errors: str, args=None, executor=None, *, signals: _Signals,
         config_errors: tuple = (ValueError,), error_prefix: str = "configuration error: ",
         until: Optional[Callable] = None, body: Optional[Callable] = None,
         run_errors: tuple = (), on_exit: Optional[Callable] = None,
         result: Optional[Callable] = None) -> int:
    """Run one node; returns the process exit code.

    node_factory   zero-argument callable building the node (after ``rclpy.init(args=args)``)
    name_for_errors  prefix of the error line (the node/executable name)
    executor       executor class or zero-argument factory (default SingleThreadedExecutor),
                   or an executor instance; created after the node
    config_errors  exceptions of the node construction reported as ``<name>: <error_prefix><exc>``
                   with exit code 2
    until          optional predicate ``until(node)``: spin in 0.1 s slices until it is true
                   (or a signal / rclpy shutdown) instead of spinning until a signal
    body           optional ``body(node) -> int | None`` run instead of an executor (a node that
                   does its own work, e.g. replay); None counts as exit code 0
    run_errors     exceptions of the spin / body / on_exit reported like config_errors (exit 2)
    on_exit        optional ``on_exit(node)`` called before the node is destroyed (e.g. to
                   finalise a file); runs with the ROS context still valid
    result         optional ``result(node) -> int``: the exit code once ``until`` ended the spin
                   (e.g. the plant's 4 when it lost its controller)
    """
    node = None
    ex = None
    rc = 0
    problem = params_file_problem(sys.argv if args is None else args)
    if problem is not None:      # read before rcl does (it takes duplicates, empty files)
        print(f"{name_for_errors}: {problem}", file=sys.stderr)
        return 2
    try:
        try:
            rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        except rcl_error() as exc:  # bad --ros-args: one line, not a traceback
            print(f"{name_for_errors}: {str(exc).splitlines()[0]}", file=sys.stderr)
            return 2
        try:
            node = node_factory()
            if hasattr(node, "add_on_set_parameters_callback"):
                # a name the node does not know, given with -p or in a params file: refused
                refuse_unknown_parameters(node, sys.argv if args is None else args)
                lock_parameters(node)   # every parameter read-only at run time (docs/authority.md)
                _say_restarted(node)
                if os.environ.get(CHECK_ENV) == "1":   # built and checked: torn down, never spun
                    print(f"{name_for_errors}: parameters checked ({CHECK_ENV}=1: not run)", file=sys.stderr)
                    body = _checked_only
        except config_errors + USER_PARAMETER_ERRORS as exc:
            signals.phase = "teardown"
            if not signals.stop_requested:      # else: stopped while the node was being built
                # bad configuration: one clear line, no traceback
                print(f"{name_for_errors}: {error_prefix}{describe_error(exc)}", file=sys.stderr)
                rc = 2
            if node is not None:                # refused once built: torn down, never spun
                _teardown(None, node, None, name_for_errors, error_prefix, run_errors, rc)
                node = None
        except Exception:
            signals.phase = "teardown"
            # a signal during a long construction can surface as another error of the half-built
            # node (e.g. from a C extension): a clean stop
            if not signals.stop_requested:
                raise
        if node is not None and body is not None:
            signals.phase = "body"
            if not signals.stop_requested:
                result = body(node)
                rc = 0 if result is None else int(result)
        elif node is not None:
            signals.phase = "spin"
            if executor is None:
                ex = SingleThreadedExecutor()
            elif isinstance(executor, Executor):
                ex = executor
            else:
                ex = executor()
            ex.add_node(node)
            # in 0.1 s slices (not ex.spin()): a signal is acted on within a slice even when no
            # callback is due
            while (not signals.stop_requested and rclpy.ok()
                   and (until is None or not until(node))):
                ex.spin_once(timeout_sec=0.1)
            if result is not None and until is not None and until(node):
                rc = int(result(node) or 0)
    except run_errors as exc:
        signals.phase = "teardown"
        print(f"{name_for_errors}: {error_prefix}{describe_error(exc)}", file=sys.stderr)
        rc = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        signals.phase = "teardown"
        rc = _teardown(ex, node, on_exit, name_for_errors, error_prefix, run_errors, rc)
    return rc


def _checked_only(node) -> int:
    return 0


def _say_restarted(node) -> None:
    """A node its supervisor started again (sfc_ros.launcher.Graph.restart sets RESTART_ENV) says so
    once it is built: a warning on its log and /rosout, so the bag and the live view carry the
    restart beside the run's own record of it."""
    from sfc_ros.launcher import RESTART_ENV

    incarnation = os.environ.get(RESTART_ENV, "")
    if incarnation:
        node.get_logger().warn(f"restarted (incarnation {incarnation}) by its supervisor: the previous "
                               "process of this node died")


def describe_error(exc: BaseException) -> str:
    """One line for a configuration error: rclpy's parameter exceptions carry (message, name)."""
    if isinstance(exc, rclpy.exceptions.ParameterException) and exc.args:
        msg = str(exc.args[0])
        name = str(exc.args[1]) if len(exc.args) > 1 else ""
        if name and name not in msg:
            msg = f"parameter {name}: {msg}"
    else:
        msg = str(exc)
    return " ".join(msg.split())


def params_file_problem(argv) -> Optional[str]:
    """Why one of the ``--params-file`` files of ``argv`` (after ``--ros-args``) cannot be read
    (sfc_contract.yamlio.load_parameter_file: missing, malformed, an alias, a duplicate key,
    empty, not a mapping), or None. Every file rcl accepts but for a duplicate key or emptiness
    passes: launch_ros' temporary files with their ``!!python/tuple`` lists, other tags, several
    documents."""
    from sfc_contract.yamlio import load_parameter_file

    for f in params_files(argv):
        try:
            load_parameter_file(f)
        except ValueError as exc:
            return str(exc)
    return None


def _teardown(ex, node, on_exit, name_for_errors, error_prefix, run_errors, rc) -> int:
    """Shut the executor down, run on_exit, destroy the node, shut rclpy down (signals ignored)."""
    try:
        if ex is not None:
            ex.shutdown(timeout_sec=0.1)
        if node is not None and on_exit is not None:
            try:
                on_exit(node)
            except run_errors as exc:
                print(f"{name_for_errors}: {error_prefix}{describe_error(exc)}", file=sys.stderr)
                rc = 2
        if node is not None:
            _wait_for_acks(node, ACK_WAIT_S)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


def _wait_for_acks(node, budget_s: float) -> None:
    """Each reliable publisher of ``node`` waits until its subscribers acknowledged everything it
    sent, all of them together at most ``budget_s``."""
    import time

    from rclpy.duration import Duration

    end = time.monotonic() + budget_s
    for pub in list(node.publishers):
        left = end - time.monotonic()
        if left <= 0:
            break
        try:
            pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
        except Exception:       # a publisher already destroyed, an invalid context: nothing to wait for
            pass
