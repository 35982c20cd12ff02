"""ROS 2 parameter files: every file rcl or launch_ros accepts is accepted by the nodes'
pre-check (sfc_contract.yamlio.load_parameter_file, run by sfc_ros.run before rclpy.init), which
still refuses a malformed, duplicate-key or empty file with one line naming it.

tests/data/launch_ros_params_*.yaml are files exactly as the real Jazzy launch_ros writes them
(its temporary parameter files: lists as ``!!python/tuple``, bytes as ``!!binary``, nested dicts
flattened): ``launch_ros_params_plant.yaml`` is what launch_ros writes for the graph's plant
values handed to a ``Node`` as a dict (sfc_closed_loop.launch.py itself hands each node a values
file of its run's log directory), ``launch_ros_params_all_types.yaml`` one value of every type a
launch file may pass (``ALL_TYPES`` below). tests/test_ros2_cli.py regenerates both
with the real launch_ros and compares them with these copies, so they cannot drift from what
launch_ros writes.
"""
from __future__ import annotations

import pytest
from conftest import ROOT

from sfc_contract.yamlio import load_parameter_file, load_yaml, loads_parameter_file
from sfc_ros.run import params_file_problem

DATA = f"{ROOT}/tests/data"

#: the parameters of launch_ros_params_all_types.yaml, as a launch file gives them to a Node
#: (``typed`` is ``ParameterValue("5", value_type=str)``) and as rcl reads them back
ALL_TYPES = {"a_bool": True, "a_bytes": "AAEC\n", "a_float": 1.5, "a_num_str": "1.0", "a_str": "text",
             "a_unicode": "\u00e9\u00c5", "an_int": 3, "bools": [True, False], "empty_str": "",
             "floats": [1.0, 2.5], "ints": [1, 2], "mixed": [1.0, 2.5], "nested.x": 1,
             "nested.y": [0.5], "strs": ["a", "b"], "subst_list": "[1, 2]", "typed": "5",
             "yes_str": "yes"}


def test_launch_ros_parameter_file_of_the_plant_is_read():
    path = f"{DATA}/launch_ros_params_plant.yaml"
    assert "!!python/tuple" in open(path).read()
    params = load_parameter_file(path)["/**"]["ros__parameters"]
    assert params["feed_schedule_times_s"] == [1950.0] and params["feed_schedule_w_cryst"] == [0.001]
    assert params["seed"] == 1 and params["initial_state"] == "steady" and params["sample_time_s"] == 50.0
    # the project's strict reader reads a tuple as a list too
    assert load_yaml(path)["/**"]["ros__parameters"]["feed_schedule_times_s"] == [1950.0]
    argv = ["plant_node", "--ros-args", "-r", "__node:=sfc_plant", "--params-file",
            f"{ROOT}/sfc_bringup/config/plant.yaml", "--params-file", path]
    assert params_file_problem(argv) is None


def test_launch_ros_parameter_file_of_every_value_type_is_read_as_rcl_reads_it():
    params = load_parameter_file(f"{DATA}/launch_ros_params_all_types.yaml")
    assert params == {"/**": {"ros__parameters": ALL_TYPES}}


def _ros(body: str) -> str:
    return "/sfc_probe:\n  ros__parameters:\n" + "".join(f"    {ln}\n" for ln in body.splitlines())


#: files rcl's parser (Jazzy rcl_yaml_param_parser) accepts, with the value it gives parameter a
ACCEPTED_BY_RCL = {
    "tuple": (_ros("a: !!python/tuple\n- 1.0\n- 2.0"), [1.0, 2.0]),
    "binary": (_ros("a: !!binary |\n  AAEC"), "AAEC\n"),
    "str tag": (_ros("a: !!str 5"), "5"),
    "int tag on a word": (_ros("a: !!int abc"), "abc"),
    "unknown scalar tag": (_ros("a: !sfc 5"), 5),
    "unknown sequence tag": (_ros("a: !sfc [1, 2]"), [1, 2]),
    "python object tag": (_ros("a: !!python/object:os.system [1]"), [1]),
    "quoted number": (_ros("a: '1.5'"), "1.5"),
    "nested namespace": (_ros("a:\n  b: 2"), None),
}
ACCEPTED_BY_RCL["unknown mapping tag"] = ("/sfc_probe: !sfc\n  ros__parameters:\n    a: 1\n", 1)
ACCEPTED_BY_RCL["two documents"] = (_ros("z: 0") + "---\n" + _ros("a: 7"), 7)
ACCEPTED_BY_RCL["wildcard node"] = ("/**:\n  ros__parameters:\n    a: 2\n", 2)

#: files the pre-check refuses although rcl takes them (it keeps the last of two keys, sets
#: nothing from an empty file), and the words of the one line
REFUSED_ALTHOUGH_RCL_TAKES_THEM = {
    "duplicate key": (_ros("a: 1\na: 2"), "duplicate key 'a' (first at line 3)"),
    "empty": ("", "empty document"),
    "comments only": ("# nothing here\n", "empty document"),
}
#: files both refuse (the pre-check with a clearer line)
REFUSED_BY_BOTH = {
    "alias": (_ros("a: &x 5\nb: *x"), "alias *x"),
    "merge key": ("base: &b\n  ros__parameters:\n    a: 1\n/sfc_probe:\n  <<: *b\n", "alias *b"),
    "tab": ("/sfc_probe:\n\tros__parameters:\n    a: 1\n", "malformed YAML at line 2"),
    "unclosed": (_ros("a: [1, 2"), "malformed YAML"),
    "a list": ("- 1\n- 2\n", "expected a mapping of node names"),
}


def _rcl_reads(tmp_path, text: str, domain: int):
    """The parameters rcl itself gives a node from this file, or the RCLError's first line."""
    import rclpy
    from rclpy.context import Context

    from sfc_ros.internals import rcl_error

    f = tmp_path / "p.yaml"
    f.write_text(text)
    ctx = Context()
    try:
        rclpy.init(args=["--ros-args", "--params-file", str(f)], context=ctx, domain_id=domain)
    except rcl_error() as exc:
        return str(exc).splitlines()[0]
    try:
        node = rclpy.create_node("sfc_probe", context=ctx,
                                 automatically_declare_parameters_from_overrides=True)
        values = {k: p.value for k, p in node._parameters.items()}
        node.destroy_node()
        return values
    finally:
        rclpy.shutdown(context=ctx)


@pytest.mark.parametrize("case", sorted(ACCEPTED_BY_RCL))
def test_what_rcl_accepts_the_pre_check_accepts(tmp_path, ros_available, ros_domain, case):
    text, a = ACCEPTED_BY_RCL[case]
    from_rcl = _rcl_reads(tmp_path, text, ros_domain)
    assert isinstance(from_rcl, dict), f"rcl refuses {case!r}: {from_rcl}"
    if a is not None:
        assert from_rcl["a"] == a
    ours = loads_parameter_file(text)
    node = ours.get("/sfc_probe", ours.get("/**"))
    if a is not None:
        assert node["ros__parameters"]["a"] == a       # the same value rcl gives
    assert params_file_problem(["x", "--ros-args", "--params-file", str(tmp_path / "p.yaml")]) is None


@pytest.mark.parametrize("case", sorted(REFUSED_ALTHOUGH_RCL_TAKES_THEM))
def test_duplicate_and_empty_files_refused_although_rcl_takes_them(tmp_path, ros_available, ros_domain, case):
    text, words = REFUSED_ALTHOUGH_RCL_TAKES_THEM[case]
    assert isinstance(_rcl_reads(tmp_path, text, ros_domain), dict)
    problem = params_file_problem(["x", "--ros-args", "--params-file", str(tmp_path / "p.yaml")])
    assert problem is not None and words in problem and str(tmp_path / "p.yaml") in problem
    assert "\n" not in problem


@pytest.mark.parametrize("case", sorted(REFUSED_BY_BOTH))
def test_files_rcl_refuses_are_refused_with_one_line(tmp_path, ros_available, ros_domain, case):
    text, words = REFUSED_BY_BOTH[case]
    assert isinstance(_rcl_reads(tmp_path, text, ros_domain), str)      # rcl's RCLError
    problem = params_file_problem(["x", "--ros-args", "--params-file", str(tmp_path / "p.yaml")])
    assert problem is not None and words in problem and str(tmp_path / "p.yaml") in problem
    assert "\n" not in problem


def test_a_bad_value_of_an_implicit_type_stays_a_string():
    # 2001-13-45 looks like a date to YAML; rcl keeps it as the string, and so does the reader
    assert loads_parameter_file(_ros("a: 2001-13-45"))["/sfc_probe"]["ros__parameters"]["a"] == "2001-13-45"


def test_plant_node_starts_with_a_launch_ros_parameter_file(ros_available, ros_domain, tmp_path):
    """The plant executable given a parameter file as launch_ros writes it (the feed schedule as
    !!python/tuple lists) starts and comes onto the graph instead of refusing the file (exit 2)."""
    from test_workspace_install import _node_names

    from sfc_ros.launcher import Graph

    text = open(f"{DATA}/launch_ros_params_plant.yaml").read()
    lines = [ln for ln in text.splitlines() if "authority_" not in ln]   # no key file here
    f = tmp_path / "launch_params_plant"
    f.write_text("\n".join(lines) + "\n")
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        node = graph.start("plant", "sfc_plant", "plant_node",
                           params_files=[f"{ROOT}/sfc_bringup/config/plant.yaml", str(f)])
        names = _node_names(ros_domain, 60.0, "sfc_plant")
        assert node.alive(), node.tail()
        assert "sfc_plant" in names, (names, node.tail())
        rc = node.stop(timeout_s=30)
    assert rc == 0 and "Traceback" not in node.output(), node.output()[-2000:]
