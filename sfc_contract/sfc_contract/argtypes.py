"""``type=`` functions for argparse options (no ROS import): numbers refused while the command
line is parsed when they are not finite or out of range, so that a NaN time-out or a negative
count never reaches the work (``sfc run --timeout nan``, ``sfc generate --burn-in -50``)."""
from __future__ import annotations

import argparse
import math


def _number(text: str, kind=float):
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (a time-out, a duration)."""
    value = _number(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be > 0")
    return value


def nonneg_float(text: str) -> float:
    """A finite number >= 0 (a rate where 0 means as fast as possible)."""
    value = _number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be >= 0")
    return value


def int_in(lo: int, hi: int):
    """An integer in [lo, hi]."""
    def parse(text: str) -> int:
        value = _number(text, int)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text!r}: must be in {lo:,} .. {hi:,}")
        return value
    parse.__name__ = f"integer {lo}..{hi}"
    return parse


#: a ROS_DOMAIN_ID (rmw: 0 .. 232 with Fast DDS's default ports)
domain_id = int_in(0, 232)
#: a TCP port (0 = any free one)
tcp_port = int_in(0, 65535)


def finite_float(text: str) -> float:
    """Any finite number (an offset where a negative value has a meaning)."""
    return _number(text)


def float_in(lo: float, hi: float):
    """A finite number in [lo, hi]."""
    def parse(text: str) -> float:
        value = _number(text)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text!r}: must be in {lo:g} .. {hi:g}")
        return value
    parse.__name__ = f"number {lo:g}..{hi:g}"
    return parse


#: a random seed (numpy's SeedSequence takes any non-negative integer; 32 bits are recorded)
seed = int_in(0, 2**32 - 1)
#: a count of something that must happen at least once
count = int_in(1, 10**9)
#: a positive integer with no bound of its own (what it costs is checked where it is known: the
#: disk a case-study-2 grid needs)
positive_int = int_in(1, 2**63 - 1)
