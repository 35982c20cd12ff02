"""Every entry point and every parameter goes through the validation (issue 27, item 6).

The cases are generated, not listed by hand, so a new option or parameter is covered the day it
is added:

* every option of every ``sfc`` command (their argparse parsers, captured as each command builds
  them) that takes a number parses it with a range (``sfc_contract.argtypes``) or a fixed set of
  choices: a plain ``type=float`` would let NaN through, a plain ``type=int`` a negative count;
* every parameter of every node's config dataclasses (``sfc_contract.config.param_specs``) is given,
  one at a time, a NaN, a value outside its range, a value of the wrong type and a name one letter
  off; the real node class, built in this process on a private domain, refuses each with an
  error naming the parameter (the executables turn it into one line and exit 2: sfc_ros.run).
"""
from __future__ import annotations

import argparse
import os

import pytest

from sfc_contract.config import param_specs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# ------------------------------------------------------------------------------ the CLI's options
class _Captured(Exception):
    pass


def _command_parsers():
    """Every parser the sfc commands build (sub-commands' parsers included): each command's main
    is called and stopped when it parses its main parser (a pre-parser, add_help=False, parses)."""
    from sfc_cli.main import SUBCOMMANDS, resolve

    found = {}
    original = argparse.ArgumentParser.parse_known_args

    def capture(self, args=None, namespace=None):
        found.setdefault(current[0], []).append(self)
        if not self.add_help:                       # a pre-parser (sfc sweep's --case-study)
            return original(self, args, namespace)
        raise _Captured()

    current = [""]
    argparse.ArgumentParser.parse_known_args = capture
    try:
        for name, (target, _) in SUBCOMMANDS.items():
            current[0] = name
            for argv in ([], ["--case-study", "2"]) if name == "sweep" else ([],):
                try:
                    resolve(target)(argv)
                except _Captured:
                    pass
    finally:
        argparse.ArgumentParser.parse_known_args = original
    out = {}
    for name, parsers in found.items():
        todo, seen = list(parsers), []
        while todo:
            p = todo.pop()
            seen.append(p)
            for a in p._actions:
                if isinstance(a, argparse._SubParsersAction):
                    todo.extend(a.choices.values())
        out[name] = seen
    return out


def test_every_numeric_option_of_every_command_is_range_checked():
    parsers = _command_parsers()
    from sfc_cli.main import SUBCOMMANDS

    assert set(parsers) == set(SUBCOMMANDS), set(SUBCOMMANDS) - set(parsers)
    plain = [f"{p.prog} {'/'.join(a.option_strings) or a.dest}: type={a.type.__name__}"
             for ps in parsers.values() for p in ps for a in p._actions
             if a.type in (int, float) and not a.choices]
    assert not plain, "options that take a number without a range (use sfc_contract.argtypes):\n" + "\n".join(plain)


@pytest.mark.parametrize("text", ["nan", "inf", "-inf", "abc", ""])
def test_argtypes_refuse_what_is_no_finite_number(text):
    from sfc_contract import argtypes

    for parse in (argtypes.positive_float, argtypes.nonneg_float, argtypes.finite_float, argtypes.float_in(0, 1)):
        with pytest.raises(argparse.ArgumentTypeError):
            parse(text)


# ------------------------------------------------------------------------------ every node parameter
def _node_classes():
    """node -> (its class, its config dataclasses, the parameters a valid start needs)."""
    from sfc_bags.config import RecorderConfig, ReplayConfig
    from sfc_estimator.narx import EstimatorConfig
    from sfc_mpc_node.mpc import MpcConfig
    from sfc_mpc_node.node_config import MpcNodeConfig
    from sfc_mpc_node.open_loop_config import OpenLoopNodeConfig
    from sfc_plant.config import PlantNodeConfig

    example = os.path.join(ROOT, "bags", "examples", "case_study_1_cqr")
    return {
        "plant": ("sfc_plant.plant_node:PlantNode", (PlantNodeConfig,), {}),
        "estimator": ("sfc_estimator.estimator_node:EstimatorNode", (EstimatorConfig,), {}),
        "mpc": ("sfc_mpc_node.mpc_node:MpcNode", (MpcNodeConfig, MpcConfig), {}),
        "open_loop": ("sfc_mpc_node.open_loop_node:OpenLoopNode", (OpenLoopNodeConfig, MpcConfig), {}),
        "recorder": ("sfc_bags.recorder_node:RecorderNode", (RecorderConfig,), {"output_dir": "@tmp"}),
        "replay": ("sfc_bags.replay_node:ReplayNode", (ReplayConfig,), {"bag": example}),
    }


def _bad_values(spec):
    """(label, value in -p syntax) for one parameter: NaN, out of range, wrong type, not a choice."""
    kind = spec.kind
    cases = []
    if kind == "float":
        cases.append(("nan", ".nan"))
        cases.append(("wrong type", "abc"))
    if kind in ("float", "int"):
        if spec.hi is not None:
            cases.append(("above range", str(int(spec.hi) * 2 + 1) if kind == "int" else repr(float(spec.hi) * 2 + 1)))
        if spec.lo is not None:
            cases.append(("below range", str(int(spec.lo) - 1) if kind == "int" else repr(float(spec.lo) - 1.0)))
    if kind == "int":
        cases.append(("wrong type", "2.5"))
    if kind == "str":
        cases.append(("wrong type", "5"))
        if spec.choices:
            cases.append(("not a choice", "no_such_choice"))
    if kind == "bool":
        cases.append(("wrong type", "abc"))
    if kind == "float[]":
        cases.append(("nan", "[.nan]"))
        cases.append(("wrong type", "abc"))
    if kind in ("int[]", "str[]", "bool[]"):
        cases.append(("wrong type", "[1.5]" if kind != "bool[]" else "[1.5]"))
    return cases


def _cases():
    out = []
    for node, (_, classes, _) in _node_classes().items():
        seen = set()
        for cls in classes:
            for spec in param_specs(cls):
                if spec.name in seen:
                    continue
                seen.add(spec.name)
                for label, value in _bad_values(spec):
                    out.append(pytest.param(node, spec.name, value, id=f"{node}-{spec.name}-{label}"))
                # a name one letter off: refused as unknown, naming the parameter
                if len(spec.name) > 3:
                    typo = spec.name[:-2] + spec.name[-1]
                    out.append(pytest.param(node, typo, "@typo:" + spec.name, id=f"{node}-{spec.name}-misspelt"))
    return out


def _build(ros_domain, dotted, args):
    import importlib

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    module, cls = dotted.split(":")
    cls = getattr(importlib.import_module(module), cls)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = cls(context=ctx, cli_args=["--ros-args", *args])
        node.destroy_node()
        return None
    except Exception as exc:  # noqa: BLE001 - the test names what it got
        return exc
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.mark.ros
@pytest.mark.parametrize("node, name, value", _cases())
def test_every_node_parameter_refuses_a_bad_value(ros_available, ros_domain, tmp_path, node, name, value):
    import rclpy.exceptions

    from sfc_ros.run import USER_PARAMETER_ERRORS, describe_error

    dotted, _, base = _node_classes()[node]
    args = []
    for k, v in base.items():
        if k == name or (value.startswith("@typo:") and value[6:] == k):
            continue
        args += ["-p", f"{k}:={str(tmp_path / 'bag') if v == '@tmp' else v}"]
    expect = name
    if value.startswith("@typo:"):
        expect = f"unknown parameter '{name}'"
        value = "1"
    args += ["-p", f"{name}:={value}"]
    exc = _build(ros_domain, dotted, args)
    assert exc is not None, f"{node} started with {name}:={value}"
    assert isinstance(exc, (ValueError, TypeError, *USER_PARAMETER_ERRORS, rclpy.exceptions.ParameterException)), \
        repr(exc)
    text = describe_error(exc)
    assert expect in text, text
    assert not (tmp_path / "bag").exists()          # the recorder created nothing
