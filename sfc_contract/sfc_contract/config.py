"""Node configuration as dataclasses: one source for every parameter's name, default, range,
choices and description.

A core declares its configuration with :func:`param` fields; the node (through
``sfc_ros.params.declare_config``) turns each field into a ROS parameter with a descriptor, reads
the values back and builds the dataclass, whose own validation then runs. The shipped parameter
files are checked against the same dataclasses (tests), so names, defaults and ranges cannot drift
apart. No ROS import here.

    @dataclass
    class EstimatorConfig:
        lag: int = param(4, "NARX lag", lo=1, hi=32)
        sample_time_s: float = param(50.0, "sample time [s]", lo=1e-3, hi=1e5)
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Dict, Iterable, Mapping, Optional, Sequence

_KEY = "sfc_param"


def param(default: Any, description: str, *, lo: Optional[float] = None,
          hi: Optional[float] = None, choices: Optional[Sequence[str]] = None,
          read_only: bool = True, ros: bool = True, ros_default: Any = None) -> Any:
    """A dataclass field that is also a node parameter.

    ``lo``/``hi`` bound numbers (inclusive), ``choices`` strings; ``ros=False`` keeps a field out of
    the node's parameters. ``ros_default`` is the parameter's default when the field's own default
    cannot be a ROS value (None, a tuple of mixed types): the node maps it back (see
    :func:`from_parameters`). Lists and tuples become array parameters.
    """
    meta = {_KEY: {"description": description, "lo": lo, "hi": hi,
                   "choices": tuple(choices) if choices else None, "read_only": read_only,
                   "ros": ros, "ros_default": ros_default}}
    if isinstance(default, (list, dict, set)):
        return dataclasses.field(default_factory=lambda d=default: type(d)(d), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """What a node needs to declare one parameter."""

    name: str
    default: Any
    description: str
    lo: Optional[float]
    hi: Optional[float]
    choices: Optional[tuple]
    read_only: bool

    @property
    def kind(self) -> str:
        """bool | int | float | str | float[] | int[] | str[] (from the default)."""
        return value_kind(self.default)

    def full_description(self) -> str:
        text = self.description
        if self.choices:
            text += f" (one of: {', '.join(self.choices)})"
        return text


def value_kind(value: Any) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "str"
    if isinstance(value, (list, tuple)):
        inner = {value_kind(v) for v in value}
        if not value or inner <= {"float", "int"} and "float" in inner:
            return "float[]"
        if inner == {"int"}:
            return "int[]"
        if inner == {"str"}:
            return "str[]"
        if inner == {"bool"}:
            return "bool[]"
    raise TypeError(f"{value!r} cannot be a node parameter")


def _default_of(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    raise TypeError(f"field {f.name} has no default")


def param_specs(cls) -> list:
    """The node parameters of a config dataclass, in field order."""
    out = []
    for f in dataclasses.fields(cls):
        meta = f.metadata.get(_KEY)
        if meta is None or not meta["ros"]:
            continue
        default = meta["ros_default"] if meta["ros_default"] is not None else _default_of(f)
        if isinstance(default, tuple):
            default = list(default)
        value_kind(default)     # raises for a default no parameter can hold
        out.append(ParamSpec(f.name, default, meta["description"], meta["lo"], meta["hi"],
                             meta["choices"], meta["read_only"]))
    return out


def check_value(spec: ParamSpec, value: Any) -> Optional[str]:
    """None if ``value`` fits the parameter (type, range, choices), else the reason."""
    kind = spec.kind
    if kind == "float" and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if kind == "float[]" and isinstance(value, (list, tuple)):
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            return f"{spec.name}: expected a list of numbers, got {value!r}"
        vals: Iterable = value
    else:
        try:
            got = value_kind(value)
        except TypeError:
            return f"{spec.name}: {value!r} is not a parameter value"
        if got != kind and not (kind.endswith("[]") and value == []):
            return f"{spec.name}: expected {kind}, got {got} ({value!r})"
        vals = value if isinstance(value, (list, tuple)) else [value]
    for v in vals:
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            if isinstance(v, float) and not math.isfinite(v):
                return f"{spec.name}: {v!r} is not finite"
            if spec.lo is not None and v < spec.lo or spec.hi is not None and v > spec.hi:
                if spec.hi is None:
                    return f"{spec.name}: {v!r} below its minimum {spec.lo}"
                if spec.lo is None:
                    return f"{spec.name}: {v!r} above its maximum {spec.hi}"
                return f"{spec.name}: {v!r} outside [{spec.lo}, {spec.hi}]"
        if spec.choices and isinstance(v, str) and v not in spec.choices:
            return f"{spec.name}: {v!r} is not one of {', '.join(spec.choices)}"
    return None


def node_value(spec: ParamSpec, value: Any) -> Any:
    """A parameter's value as the node reads it (``sfc_ros.params.declare_config``, and the
    in-process runner from the same files): an array that is not set (an empty YAML list loads as
    not set) is empty, a tuple a list, a float array all floats, the ``[""]`` that stands in rclpy for
    an empty string array empty. ValueError ``parameter <reason>`` if it does not fit."""
    if spec.kind.endswith("[]") and value is None:
        value = []
    if isinstance(value, tuple):
        value = list(value)
    if spec.kind == "float[]" and isinstance(value, list) and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        value = [float(v) for v in value]
    if spec.kind == "str[]" and value == [""]:
        value = []
    reason = check_value(spec, value)
    if reason:
        raise ValueError(f"parameter {reason}")
    return value


def check_mapping(cls, values: Mapping[str, Any], where: str = "") -> list:
    """Every problem of a parameter mapping (e.g. a YAML file's ros__parameters) against ``cls``:
    unknown names and values that do not fit. ``use_sim_time`` is every node's own."""
    specs = {s.name: s for s in param_specs(cls)}
    problems = []
    for name, value in values.items():
        if name == "use_sim_time":
            continue
        if name not in specs:
            from .names import did_you_mean

            problems.append(f"{where}{name}: not a parameter of {cls.__name__}{did_you_mean(name, specs)}")
            continue
        reason = check_value(specs[name], value)
        if reason:
            problems.append(where + reason)
    return problems


def from_parameters(cls, values: Mapping[str, Any], **extra):
    """Build ``cls`` from node parameter values (array parameters back to tuples where the field's
    default is a tuple; a ``ros_default`` sentinel back to the field's default)."""
    kwargs: Dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name not in values:
            continue
        meta = f.metadata.get(_KEY) or {}
        v = values[f.name]
        if meta.get("ros_default") is not None and v == meta["ros_default"]:
            v = _default_of(f)
        elif isinstance(_default_of(f), tuple) and isinstance(v, list):
            v = tuple(v)
        elif isinstance(_default_of(f), float) and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        kwargs[f.name] = v
    kwargs.update(extra)
    return cls(**kwargs)
