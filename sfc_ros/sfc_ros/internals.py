"""The two places where sfc reaches past rclpy's public API, each behind one function, so that a
new rclpy that changes them breaks here, loudly and by name, not somewhere in a node:

* :func:`take_queued` -- the messages already queued on a subscription, taken without a trip
  through the executor (``Subscription.handle`` as a context manager, ``handle.take_message``): the
  plant drains setpoints, the MPC node takes the newest state, the recorder drains its backlog;
* :func:`rcl_error` -- the exception ``rclpy.init`` raises for bad ``--ros-args``
  (``rclpy.impl.implementation_singleton.rclpy_implementation.RCLError``).

:func:`check` tries both against the installed rclpy (tests/test_ros_internals.py runs it).
"""
from __future__ import annotations

from typing import Iterator, List, Optional, Tuple

TAKE_CALL = "Subscription.handle.take_message(msg_type, raw) inside 'with Subscription.handle'"
RCL_ERROR_CALL = "rclpy.impl.implementation_singleton.rclpy_implementation.RCLError"


class RclpyChanged(RuntimeError):
    """The installed rclpy no longer has an internal call sfc relies on (the message names it)."""


def _rclpy_version() -> str:
    try:
        from importlib.metadata import version

        return version("rclpy")
    except Exception:               # pragma: no cover - a source install without metadata
        return "unknown"


def take_queued(subscription, raw: bool = True, limit: Optional[int] = None) -> Iterator[Tuple[object, dict]]:
    """Yield ``(message, info)`` for the messages already queued on ``subscription`` (at most
    ``limit``), oldest first, without waiting; ``message`` is the serialized bytes with ``raw``.
    The subscription's handle is held while the generator runs (consume it in one go). rclpy's
    InvalidHandle (a subscription being destroyed) passes through."""
    try:
        handle = subscription.handle
        take = handle.take_message
        handle.__enter__
    except AttributeError as exc:
        raise RclpyChanged(f"rclpy {_rclpy_version()}: {TAKE_CALL} is gone ({exc}); "
                           "sfc_ros.internals.take_queued needs another way to take queued messages") from None
    msg_type = subscription.msg_type
    n = 0
    with handle:
        while limit is None or n < limit:
            got = take(msg_type, raw)
            if got is None:
                return
            yield got
            n += 1


def take_one(subscription, raw: bool = True) -> Optional[Tuple[object, dict]]:
    """The next queued ``(message, info)`` on ``subscription``, None when nothing is queued."""
    return next(take_queued(subscription, raw, limit=1), None)


def rcl_error() -> type:
    """The exception type ``rclpy.init`` raises for arguments rcl refuses."""
    try:
        from rclpy.impl.implementation_singleton import rclpy_implementation

        err = rclpy_implementation.RCLError
    except (ImportError, AttributeError) as exc:
        raise RclpyChanged(f"rclpy {_rclpy_version()}: {RCL_ERROR_CALL} is gone ({exc}); "
                           "sfc_ros.internals.rcl_error needs another way to catch bad --ros-args") from None
    if not (isinstance(err, type) and issubclass(err, BaseException)):
        raise RclpyChanged(f"rclpy {_rclpy_version()}: {RCL_ERROR_CALL} is no exception type ({err!r})")
    return err


def check(domain_id: Optional[int] = None) -> List[str]:
    """Each internal call tried on the installed rclpy: the problems, one line each (empty: fine).
    ``rcl_error`` with a malformed ``-p``, ``take_queued`` on a real subscription of a private
    context (a message published by the same node, taken without the executor)."""
    import time

    import rclpy
    from builtin_interfaces.msg import Time
    from rclpy.signals import SignalHandlerOptions

    problems = []
    opts = dict(signal_handler_options=SignalHandlerOptions.NO, domain_id=domain_id)
    try:
        err = rcl_error()
        ctx = rclpy.Context()
        try:
            rclpy.init(args=["--ros-args", "-p", "no_value"], context=ctx, **opts)
            rclpy.try_shutdown(context=ctx)
            problems.append(f"rclpy {_rclpy_version()}: rclpy.init took a malformed '-p no_value' "
                            f"instead of raising {RCL_ERROR_CALL}")
        except err:
            pass
    except RclpyChanged as exc:
        problems.append(str(exc))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, **opts)
    try:
        node = rclpy.create_node("sfc_internals_check", context=ctx, start_parameter_services=False)
        sub = node.create_subscription(Time, "sfc_internals_check", lambda _m: None, 10, raw=True)
        node.create_publisher(Time, "sfc_internals_check", 10).publish(Time(sec=1, nanosec=2))
        got = None
        deadline = time.monotonic() + 30.0          # a budget for a loaded machine, not a figure
        while got is None and time.monotonic() < deadline:
            try:
                got = take_one(sub, raw=True)
            except RclpyChanged as exc:
                problems.append(str(exc))
                break
            time.sleep(0.01)
        if got is not None and not (isinstance(got[0], bytes) and isinstance(got[1], dict)):
            problems.append(f"rclpy {_rclpy_version()}: {TAKE_CALL} returned ({type(got[0]).__name__}, "
                            f"{type(got[1]).__name__}), not (bytes, dict)")
        elif got is None and not problems:
            problems.append(f"rclpy {_rclpy_version()}: {TAKE_CALL} took nothing of a message the same "
                            "node published")
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    return problems
