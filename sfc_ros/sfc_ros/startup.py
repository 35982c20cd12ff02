"""Signals before :func:`sfc_ros.run.run_node` takes over: a node module's first lines.

A node executable spends its first second importing (rclpy, numpy, CasADi). A SIGINT there would
print a KeyboardInterrupt traceback and a SIGTERM would kill the process with -15. Every node
module therefore starts with::

    from sfc_ros.startup import guard_imports, quiet_exit
    guard_imports()
    try:
        ...the heavy imports...
    except KeyboardInterrupt:
        quiet_exit()

:func:`guard_imports` installs its handlers only when the node's main is what the process runs: the
module is imported by its executable's entry point (the console script ``ros2 run``, launch_ros and
``sfc_ros.launcher`` start, whose ``EntryPoint.load`` imports it to call its ``main``) or run as
``__main__`` (``python -m``). Imported by anything else -- a test, the in-process runner, a tool
reading a node's constants -- it changes nothing: no handler, no signal mask.

No rclpy import here (this module must be cheap).
"""
from __future__ import annotations

import linecache
import os
import signal
import sys
import threading

#: the signals that stop a node
STOP_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM})


_interrupted = False


def _interrupt_once(signum, frame) -> None:
    """The first stop signal ends the process at once (exit 0), any further one is ignored (two
    held signals arrive together; the second must not interrupt the exit the first one started).

    It exits instead of raising KeyboardInterrupt: the signal can arrive while Python runs a
    callback whose exceptions it only reports ("Exception ignored in ... _get_module_lock"),
    which printed a traceback and lost the interrupt. Before run_node takes over there is no ROS
    context and nothing to clean up."""
    global _interrupted
    if not _interrupted:
        _interrupted = True
        quiet_exit()


def guard_imports() -> None:
    """In a node's executable (see the module docstring; elsewhere nothing): make SIGINT and SIGTERM
    end the process quietly (once, in the main thread) until run_node installs its own handlers,
    and deliver what a launcher held back (``sfc_ros.launcher.Graph.start(hold_signals=True)``)."""
    if threading.current_thread() is not threading.main_thread():
        return
    if not runs_as_entry_point(sys._getframe(1)):
        return
    for sig in STOP_SIGNALS:
        if signal.getsignal(sig) in (signal.SIG_DFL, signal.default_int_handler, None):
            signal.signal(sig, _interrupt_once)
    try:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)   # a held signal comes now
        threading.current_thread()
    except KeyboardInterrupt:
        quiet_exit()


#: modules whose frames lie between an entry point's ``load`` and the module it imports
_IMPORT_MACHINERY = frozenset({"importlib", "importlib._bootstrap", "importlib._bootstrap_external",
                               "importlib.metadata", "importlib_metadata", "pkg_resources"})
_ENTRY_GROUPS = frozenset({"console_scripts", "gui_scripts"})


def runs_as_entry_point(frame) -> bool:
    """Whether the module whose top-level code runs in ``frame`` is the process's entry point: it is
    ``__main__`` (``python -m``, a script), or the frames between its import and the ``__main__``
    script are only the import machinery, one of them an entry point's ``load`` of this very module
    (a setuptools / colcon console script), or the ``__main__`` script's line importing it is
    ``from <module> import ...`` (a pip console script)."""
    name = frame.f_globals.get("__name__")
    if name == "__main__":
        return True
    loaded = False
    f = frame.f_back
    while f is not None:
        g = f.f_globals.get("__name__")
        if g == "__main__":
            if loaded:
                return True
            line = linecache.getline(f.f_code.co_filename, f.f_lineno).strip()
            return line.startswith(f"from {name} import ")
        if g not in _IMPORT_MACHINERY and not f.f_code.co_filename.startswith("<frozen importlib"):
            return False                 # imported by other code (a test, a tool, another module)
        ep = f.f_locals.get("self") if f.f_code.co_name == "load" else None
        if ep is not None and getattr(ep, "group", None) in _ENTRY_GROUPS and getattr(ep, "module", None) == name:
            loaded = True
        f = f.f_back
    return False


def ignore_stop_signals() -> None:
    """SIGINT and SIGTERM ignored from now on (the process is on its way out)."""
    if threading.current_thread() is threading.main_thread():
        for sig in STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)


def quiet_exit(code: int = 0) -> None:
    """Leave at once without a traceback (a signal came during the imports): no further signal
    can interrupt the exit."""
    ignore_stop_signals()
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(code)
