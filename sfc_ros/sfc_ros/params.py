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


def declare_config(node, cls, *, last: bool = False, **extra):
    """Declare every parameter of the config dataclass ``cls`` on ``node`` (name, default, range,
    description from the dataclass), read the values and build ``cls`` (its own validation runs).

    Raises ValueError naming the parameter when a value does not fit (type, range, choices).
    ``last``: these are the node's last parameters, so an override it has not declared is refused
    first (:func:`refuse_unknown_parameters`: a misspelt name before a value's check).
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
    if last:
        refuse_unknown_parameters(node)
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


# ------------------------------------------------------------------------------------------------
# unknown names: rclpy ignores a parameter override that the node never declares (a misspelt
# `-p lockstep_timout_s:=3` or a params file's `seeed: 4` would run on the defaults without a word)
#: parameters rclpy itself declares on every node
RCLPY_OWN = ("use_sim_time", "start_type_description_service")


def unknown_parameters(node) -> list:
    """The names of ``node``'s parameter overrides (``-p``, its keys of every ``--params-file``,
    ``/**`` included, and ``parameter_overrides=``) that it has not declared."""
    overrides = getattr(node, "_parameter_overrides", None) or {}
    return sorted(n for n in overrides if n not in RCLPY_OWN and not node.has_parameter(n))


def refuse_unknown_parameters(node, argv=None) -> None:
    """ValueError naming every parameter override ``node`` has not declared, each with the nearest
    declared name, or a node key of a ``--params-file`` in ``argv`` (default: the process's
    arguments) that applies to no node (:func:`params_file_node_keys_problem`). Call it once every
    parameter is declared and before anything is created (a bag directory, a solver):
    ``declare_config(..., last=True)`` does; sfc_ros.run.run_node calls it again for every node
    once it is built (idempotent)."""
    import sys

    from sfc_contract.names import unknown_names

    unknown = unknown_parameters(node)
    if unknown:
        declared = [n for n in node._parameters if n not in RCLPY_OWN]
        raise ValueError(f"{unknown_names('parameter', unknown, declared)} of node {node.get_name()}")
    problem = params_file_node_keys_problem(node, sys.argv if argv is None else argv)
    if problem:
        raise ValueError(problem)


def graph_node_names() -> tuple:
    """The ROS node names of the sfc graph (sfc_contract.graph.NODE_TABLE) and the project's other
    executables: a parameter file's node key must apply to one of them."""
    from sfc_contract.graph import NODE_TABLE

    return tuple(sorted({row[2] for row in NODE_TABLE.values()} | {"sfc_replay", "sfc_responder"}))


def params_file_node_keys_problem(node, argv) -> "str | None":
    """Why a ``--params-file`` of ``argv`` (after ``--ros-args``) has a node key that applies to no
    node: neither to ``node`` (its name and namespace, rcl's ``*`` / ``**`` wildcards) nor to
    another node of the sfc graph (a file may hold several nodes' sections); None when all apply.
    A misspelt key (``sfc_plnt:``) would otherwise leave every value in it unused."""
    from sfc_contract.names import did_you_mean, node_key_matches
    from sfc_contract.yamlio import load_parameter_file

    fqn = node.get_fully_qualified_name()
    names = (node.get_name(), *graph_node_names())
    for path in params_files(argv):
        try:
            doc = load_parameter_file(path)
        except ValueError:
            continue          # sfc_ros.run.params_file_problem reports it before rclpy starts
        for key in _node_keys(doc):
            if node_key_matches(key, fqn) or any(node_key_matches(key, "/" + n) for n in names):
                continue
            hint = did_you_mean(str(key).strip("/"), names)
            return (f"parameter file {path}: node key {key!r} applies to no node{hint}; the nodes are "
                    f"{', '.join(names[1:])} (this one: {fqn})")
    return None


def _node_keys(doc, prefix: str = ""):
    """The node keys of a parameter file's mapping: ``name`` or ``/ns/name``, with rcl's nested
    form ``{ns: {name: {ros__parameters: ...}}}`` joined into one key."""
    if not isinstance(doc, dict):
        return
    for key, body in doc.items():
        name = f"{prefix}/{str(key).strip('/')}" if prefix else str(key)
        if isinstance(body, dict) and "ros__parameters" not in body and body:
            yield from _node_keys(body, name)
        else:
            yield name


def params_files(argv) -> list:
    """The ``--params-file`` arguments of ``argv`` (in its ``--ros-args`` sections)."""
    argv = [str(a) for a in (argv or [])]
    files, in_ros = [], False
    for i, a in enumerate(argv):
        if a == "--ros-args":
            in_ros = True
        elif a == "--":
            in_ros = False
        elif in_ros and a == "--params-file" and i + 1 < len(argv):
            files.append(argv[i + 1])
    return files
