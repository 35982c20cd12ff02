"""Strict YAML reading: a malformed file, a duplicate key or an empty document is an error that
names the file and the place, never a traceback and never a silent default.

Two readers:

* :func:`load_yaml` / :func:`loads_yaml`: the project's own files (scenarios, model parameters, bag
  metadata). Safe YAML plus one tag: ``!!python/tuple`` is read as a list (PyYAML's ``yaml.dump``
  writes a tuple that way, launch_ros among others).
* :func:`load_parameter_file` / :func:`loads_parameter_file`: a ROS 2 parameter file given to a
  node with ``--params-file``. It accepts every file rcl's parameter parser
  (rcl_yaml_param_parser) accepts -- rcl ignores the tags of mappings and sequences and of
  scalars except ``!!str``, so ``!!python/tuple`` and ``!!binary`` (both written by launch_ros'
  temporary parameter files), ``!!python/object...`` or ``!foo`` pass, and several documents in
  one file add up -- and refuses, unlike rcl, a duplicate key (rcl silently takes the last) and
  an empty file (rcl silently sets nothing), besides malformed YAML and aliases (rcl refuses
  those too, with a less clear message).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate mapping keys."""


def _construct_mapping(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False):
    seen = {}
    for key_node, _value_node in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            mark = key_node.start_mark
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r} (first at line {seen[key] + 1})", mark)
        seen[key] = key_node.start_mark.line
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


def _construct_tuple_as_list(loader: _StrictLoader, node: yaml.SequenceNode):
    return loader.construct_sequence(node, deep=True)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
_StrictLoader.add_constructor("tag:yaml.org,2002:python/tuple", _construct_tuple_as_list)


def _read_text(path: Path, what: str) -> str:
    """The text of ``path``; ValueError naming ``what`` and the path if it is missing, a directory
    or unreadable."""
    try:
        return path.read_text()
    except FileNotFoundError:
        raise ValueError(f"{what} {path}: no such file") from None
    except IsADirectoryError:
        raise ValueError(f"{what} {path}: is a directory") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{what} {path}: cannot read ({exc})") from None


def _malformed(where: str, exc: yaml.YAMLError) -> ValueError:
    """The one-line error of a YAML syntax error: where, and the line and column if known."""
    mark = getattr(exc, "problem_mark", None)
    at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    return ValueError(f"{where}: malformed YAML{at}: {problem}")


def load_yaml(path: str | Path, *, what: str = "YAML file") -> Any:
    """The parsed document of ``path``. Raises ValueError (missing, unreadable, malformed,
    duplicate key, empty) with the path and, where known, the line."""
    path = Path(path)
    return loads_yaml(_read_text(path, what), where=f"{what} {path}")


def loads_yaml(text: str, *, where: str = "YAML text") -> Any:
    """The parsed document of ``text`` (e.g. YAML stored inside another file), as strictly as
    :func:`load_yaml`; the ValueError starts with ``where``."""
    try:
        doc = yaml.load(text, Loader=_StrictLoader)
    except yaml.YAMLError as exc:
        raise _malformed(where, exc) from None
    if doc is None:
        raise ValueError(f"{where}: empty document")
    return doc


# --- ROS 2 parameter files ---------------------------------------------------------------------

_STR_TAG = "tag:yaml.org,2002:str"


class _ParameterFileLoader(yaml.SafeLoader):
    """Composes the node graph only (no tag constructors run); refuses aliases as rcl does."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None, None, f"alias *{event.anchor} (ROS parameter files take no aliases)",
                event.start_mark)
        return super().compose_node(parent, index)


def _plain_scalar(loader: _ParameterFileLoader, node: yaml.ScalarNode) -> Any:
    """The value of a scalar as rcl types it, near enough for reading: a quoted one or one tagged
    ``!!str`` is a string; any other tag is ignored and the scalar typed as if untagged; a value
    its implicit type cannot hold (``2001-13-45``) stays the string."""
    if node.tag == _STR_TAG:
        return node.value
    tag = loader.resolve(yaml.ScalarNode, node.value, (node.style is None, False))
    if tag == _STR_TAG:
        return node.value
    try:
        return loader.yaml_constructors[tag](
            loader, yaml.ScalarNode(tag, node.value, node.start_mark, node.end_mark, node.style))
    except (ValueError, OverflowError, yaml.YAMLError):
        return node.value


def _parameter_value(loader: _ParameterFileLoader, node: yaml.Node, where: str) -> Any:
    """The plain Python value of a composed node: tags ignored (but ``!!str``), a mapping's keys
    strings and unique."""
    if isinstance(node, yaml.ScalarNode):
        return _plain_scalar(loader, node)
    if isinstance(node, yaml.SequenceNode):
        return [_parameter_value(loader, item, where) for item in node.value]
    out: dict = {}
    first_line: dict = {}
    for key_node, value_node in node.value:
        line = key_node.start_mark.line + 1
        if not isinstance(key_node, yaml.ScalarNode):
            raise ValueError(f"{where}: malformed YAML at line {line}, column "
                             f"{key_node.start_mark.column + 1}: a key must be a plain name")
        key = key_node.value
        if key in first_line:
            raise ValueError(f"{where}: malformed YAML at line {line}, column "
                             f"{key_node.start_mark.column + 1}: duplicate key {key!r} "
                             f"(first at line {first_line[key]})")
        first_line[key] = line
        out[key] = _parameter_value(loader, value_node, where)
    return out


def _merge(into: dict, doc: dict) -> None:
    for key, value in doc.items():
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = value


def load_parameter_file(path: str | Path, *, what: str = "parameter file") -> dict:
    """The parameters of the ROS 2 parameter file ``path`` (``{node name: {"ros__parameters":
    {...}}}``, several documents merged in order, as rcl does). Raises ValueError (missing,
    unreadable, malformed, an alias, a duplicate key, empty, not a mapping) with the path and,
    where known, the line."""
    path = Path(path)
    return loads_parameter_file(_read_text(path, what), where=f"{what} {path}")


def loads_parameter_file(text: str, *, where: str = "parameter file") -> dict:
    """:func:`load_parameter_file` of a text; the ValueError starts with ``where``."""
    loader = _ParameterFileLoader(text)
    out: dict = {}
    documents = 0
    try:
        while loader.check_node():
            node = loader.get_node()
            if node is None or (isinstance(node, yaml.ScalarNode) and node.value == ""
                                and node.style is None):
                continue                    # an empty document between '---' lines
            if not isinstance(node, yaml.MappingNode):
                line = node.start_mark.line + 1
                raise ValueError(f"{where}: expected a mapping of node names at line {line}, got a "
                                 f"{'list' if isinstance(node, yaml.SequenceNode) else 'scalar'}")
            _merge(out, _parameter_value(loader, node, where))
            documents += 1
    except yaml.YAMLError as exc:
        raise _malformed(where, exc) from None
    finally:
        loader.dispose()
    if not documents:
        raise ValueError(f"{where}: empty document")
    return out
