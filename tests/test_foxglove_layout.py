"""The shipped Foxglove layout (sfc_foxglove/layouts/sfc_plant.json): valid JSON in the format the
Foxglove app imports, every panel of the tree configured, and every message path it names a topic
of the contract (sfc_contract.topics.ALL) and a field that exists in the message definitions --
sfc_interfaces/msg/*.msg of this repository, the standard ones from the venv's share/*/msg."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import ROOT

from sfc_bags import msgdefs
from sfc_contract.topics import ALL
from sfc_foxglove import layout as fl
from sfc_testing.demo_publisher import TOPICS as CONTRACT_TYPES

REPO = Path(ROOT)
#: panel types of the Foxglove app (export/import format ids) this layout may use
KNOWN_PANELS = {"Plot", "StateTransitions", "RawMessages", "DiagnosticSummary", "DiagnosticStatusPanel",
                "Tab", "TopicGraph", "Parameters", "Indicator", "Gauge", "Table"}


def msg_text(type_name: str) -> str:
    """The .msg text of 'pkg/Type': sfc_interfaces from the source tree, others from the ament
    index (the venv's share/<pkg>/msg)."""
    pkg, _, name = msgdefs.split_type(type_name)
    if pkg == "sfc_interfaces":
        return (REPO / "sfc_interfaces" / "msg" / f"{name}.msg").read_text()
    return msgdefs.full_definition(f"{pkg}/msg/{name}").split("\n" + msgdefs.DELIMITER)[0]


@pytest.fixture(scope="module")
def doc():
    return fl.load_layout()


def test_layout_is_the_shipped_file_and_valid_json(doc):
    path = fl.layout_path()
    assert path == REPO / "sfc_foxglove" / "layouts" / "sfc_plant.json"
    assert json.loads(path.read_text()) == doc
    assert set(doc) == {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    assert "sfc_foxglove/layouts/sfc_plant.json" in (REPO / "sfc_foxglove" / "README.md").read_text()


def test_every_panel_of_the_tree_is_configured_and_known(doc):
    shown = fl.layout_panels(doc)
    assert len(shown) == len(set(shown))
    assert set(shown) == set(doc["configById"]), set(shown) ^ set(doc["configById"])
    for pid in shown:
        assert "!" in pid and fl.panel_type(pid) in KNOWN_PANELS, pid

    def splits(node):
        if isinstance(node, dict):
            assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
            splits(node["first"])
            splits(node["second"])

    splits(doc["layout"])


def test_the_shipped_file_is_what_the_generator_makes(doc):
    assert doc == json.loads(json.dumps(fl.build_layout()))   # python -m sfc_foxglove.layout --write


def test_message_paths_name_contract_topics_and_existing_fields(doc):
    """Every path names a contract topic and a field of its message; a user script's output
    names a field the script computes from a field that exists."""
    paths = fl.message_paths(doc)
    assert len(paths) >= 20
    assert set(CONTRACT_TYPES) == set(ALL)
    for pid, text in paths:
        shown = fl.contract_path(text)                              # KeyError: no such script field
        p = fl.parse_message_path(shown)
        assert p.topic in ALL, f"{pid}: {text}: {p.topic} is not a topic of the contract"
        fl.resolve_path(p, CONTRACT_TYPES[p.topic][0], msg_text)      # KeyError names a missing field
    for s in fl.SCRIPTS:
        for out_field, in_field in s.output_fields().items():
            fl.resolve_path(fl.parse_message_path(f"{s.input_topic}.{in_field}"),
                            CONTRACT_TYPES[s.input_topic][0], msg_text)


def test_user_scripts_read_one_contract_topic_and_publish_their_fields(doc):
    """The app compiles the scripts (TypeScript): each names its input, its output under
    /studio_script/, an Output type with every field the plots read, and scales SI to the
    display unit."""
    assert set(doc["userNodes"]) == {f"script-{s.name}" for s in fl.SCRIPTS}
    used = {fl.parse_message_path(t).topic for _pid, t in fl.message_paths(doc)}
    for s in fl.SCRIPTS:
        src = doc["userNodes"][f"script-{s.name}"]["sourceCode"]
        assert doc["userNodes"][f"script-{s.name}"]["name"] == s.name
        assert f'export const inputs = ["{s.input_topic}"];' in src and s.input_topic in ALL
        assert f'export const output = "{fl.SCRIPT_PREFIX}{s.name}";' in src and s.output in used
        for out_field, in_field in s.output_fields().items():
            assert f"{out_field}:" in src.split("type Output =")[1].split("};")[0], (s.name, out_field)
            assert f"m.{in_field}" in src
    assert fl.UM_PER_M == 1e6 and abs(fl.ML_MIN_PER_M3S * 3.3333333e-7 - 20.0) < 1e-5   # 20 mL/min


def test_the_layout_shows_what_the_issue_asks_for(doc):
    named = {fl.contract_path(text) for _pid, text in fl.message_paths(doc)}
    for field in ("t_pm_k", "t_tm_k", "c_pm_kgkg", "d10_m", "d50_m", "d90_m"):
        assert f"/sfc/plant/outlet.{field}" in named
    assert "/sfc/mpc/diagnostics.d90_max_m" in named
    for flow in ("q_pm_m3s", "q_air_m3s", "q_tm_m3s"):
        assert {f"/sfc/plant/applied_setpoint.{flow}", f"/sfc/setpoint.{flow}"} <= named
    assert {"/sfc/plant/feed.w_cryst", "/sfc/mpc/diagnostics.solve_time_s", "/sfc/mpc/diagnostics.fallback",
            "/sfc/plant/psd.counts[:]", "/sfc/plant/applied_setpoint.source",
            "/sfc/plant/applied_setpoint.held", "/diagnostics"} <= named
    types = {fl.panel_type(pid) for pid in fl.layout_panels(doc)}
    assert {"Plot", "RawMessages", "DiagnosticSummary", "StateTransitions"} <= types
    psd = [doc["configById"][pid] for pid, text in fl.message_paths(doc)
           if fl.contract_path(text) == "/sfc/plant/psd.counts[:]"]
    # the latest histogram against its bin centres
    assert psd[0]["xAxisVal"] == "currentCustom"
    assert fl.contract_path(psd[0]["xAxisPath"]["value"]) == "/sfc/plant/psd.bin_edges_m[:]"
    for pid in fl.layout_panels(doc):       # time plots start at the run's start, y fitted (auto)
        cfg = doc["configById"][pid]
        if fl.panel_type(pid) == "Plot" and cfg["xAxisVal"] == "timestamp":
            assert cfg["minXValue"] == 0 and "followingViewWidth" not in cfg
            assert "minYValue" not in cfg and "maxYValue" not in cfg
            assert cfg["lichtblickPanelTitle"]


def test_the_layout_is_installed():
    installed = Path(REPO / "ros_ws" / "install" / "share" / "sfc_foxglove" / "layouts" / "sfc_plant.json")
    assert installed.is_file() and json.loads(installed.read_text()) == fl.load_layout()
