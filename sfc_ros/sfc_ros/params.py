"""ParameterDescriptor builders used by every sfc node.

All functions return a fresh ``rcl_interfaces.msg.ParameterDescriptor``.  rclpy infers a
statically typed parameter's type from its default value, so ``type`` only matters for
``dynamic_typing`` descriptors (which keep PARAMETER_NOT_SET: any type is accepted).
"""
from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType


def float_range(lo, hi, description: str, *, read_only: bool = True,
                dynamic_typing: bool = False, show_range: bool = False) -> ParameterDescriptor:
    """A double in [lo, hi] (checked by rclpy for doubles).

    ``dynamic_typing`` also accepts an integer (e.g. ``-p real_time_factor:=500``; the node must
    then check the range itself); ``show_range`` appends ``(range lo .. hi)`` to the description.
    """
    if show_range:
        description = f"{description} (range {lo:g} .. {hi:g})"
    return ParameterDescriptor(
        description=description, read_only=read_only, dynamic_typing=dynamic_typing,
        floating_point_range=[FloatingPointRange(from_value=float(lo), to_value=float(hi),
                                                 step=0.0)])


def int_range(lo, hi, description: str, *, read_only: bool = True) -> ParameterDescriptor:
    """An integer in [lo, hi] (step 1)."""
    return ParameterDescriptor(
        description=description, read_only=read_only,
        integer_range=[IntegerRange(from_value=int(lo), to_value=int(hi), step=1)])


def typed(description: str, param_type: int, *, read_only: bool = False) -> ParameterDescriptor:
    """A described parameter of the given ``rcl_interfaces.msg.ParameterType``."""
    return ParameterDescriptor(description=description, type=param_type, read_only=read_only)


def string(description: str, *, read_only: bool = True, choices=None,
           constraints: str = "") -> ParameterDescriptor:
    """A string; ``choices`` appends ``(one of: a, b)`` to the description,
    ``constraints`` fills ``additional_constraints``."""
    if choices:
        description = f"{description} (one of: {', '.join(choices)})"
    return ParameterDescriptor(description=description, read_only=read_only,
                               additional_constraints=constraints,
                               type=ParameterType.PARAMETER_STRING)


def boolean(description: str, *, read_only: bool = True) -> ParameterDescriptor:
    """A bool."""
    return typed(description, ParameterType.PARAMETER_BOOL, read_only=read_only)


def dynamic(description: str = "", *, read_only: bool = False) -> ParameterDescriptor:
    """Any type (dynamic typing): e.g. a double that may be given as an integer."""
    return ParameterDescriptor(description=description, read_only=read_only, dynamic_typing=True)


def dynamic_array(description: str, *, read_only: bool = True) -> ParameterDescriptor:
    """A dynamically typed array, so that YAML integer lists ([1750]) pass as well as [1750.0]."""
    return dynamic(description, read_only=read_only)


# ----------------------------------------------------------------------------------------------
# parameters generated from a core's config dataclass (sfc_contract.config)
# ----------------------------------------------------------------------------------------------
def descriptor_for(spec) -> ParameterDescriptor:
    """The descriptor of one :class:`sfc_contract.config.ParamSpec`."""
    kind = spec.kind
    desc = spec.full_description()
    if kind == "float" and spec.lo is not None and spec.hi is not None:
        # dynamic typing lets `-p x:=5` (an integer) through; declare_config checks the range
        return float_range(spec.lo, spec.hi, desc, read_only=spec.read_only, dynamic_typing=True,
                           show_range=False)
    if kind == "int" and spec.lo is not None and spec.hi is not None:
        return int_range(spec.lo, spec.hi, desc, read_only=spec.read_only)
    if kind == "float" or kind == "float[]":
        return dynamic(desc, read_only=spec.read_only)
    types = {"bool": ParameterType.PARAMETER_BOOL, "int": ParameterType.PARAMETER_INTEGER,
             "str": ParameterType.PARAMETER_STRING, "int[]": ParameterType.PARAMETER_INTEGER_ARRAY,
             "str[]": ParameterType.PARAMETER_STRING_ARRAY,
             "bool[]": ParameterType.PARAMETER_BOOL_ARRAY}
    return typed(desc, types[kind], read_only=spec.read_only)


def declare_config(node, cls, **extra):
    """Declare every parameter of the config dataclass ``cls`` on ``node`` (name, default, range,
    description from the dataclass), read the values and build ``cls`` (its own validation runs).

    Raises ValueError naming the parameter when a value does not fit (type, range, choices).
    ``extra`` fields are passed to ``cls`` as they are (e.g. values not given as parameters).
    """
    from sfc_contract.config import from_parameters, node_value, param_specs

    values = {}
    for spec in param_specs(cls):
        default = spec.default
        if spec.kind == "str[]" and default == []:
            default = [""]       # rclpy cannot infer the type of an empty list
        node.declare_parameter(spec.name, default, descriptor_for(spec))
        values[spec.name] = node_value(spec, node.get_parameter(spec.name).value)
    return from_parameters(cls, values, **extra)


# ------------------------------------------------------------------------------------------------
# every parameter read-only at run time (docs/authority.md)
READ_ONLY_REASON = ("read-only at run time: every parameter of an sfc node is set when it starts "
                    "(docs/authority.md); command_mode changes only through an operator-signed request "
                    "(sfc operator mode MODE --key FILE)")


def lock_parameters(node) -> None:
    """Refuse every parameter set through the parameter services from now on (use_sim_time and the
    descriptors declared writable included), with :data:`READ_ONLY_REASON` naming the parameters.
    The node itself may still set one while its attribute ``_sfc_internal_set`` is True (the plant
    showing a signed command_mode change). sfc_ros.run.run_node calls it once the node is built."""
    from rcl_interfaces.msg import SetParametersResult

    def refuse(params):
        if getattr(node, "_sfc_internal_set", False):
            return SetParametersResult(successful=True)
        names = ", ".join(str(p.name)[:64] for p in list(params)[:8])
        return SetParametersResult(successful=False, reason=f"{names}: {READ_ONLY_REASON}")

    node.add_on_set_parameters_callback(refuse)
