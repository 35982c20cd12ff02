"""The live view and a recorded bag as an operator sees them: the shipped layout in the real app
(Lichtblick's web build, the open-source continuation of Foxglove Studio) in headless Chromium.

One case-study run (the graph `sfc run --live` starts, recording, with the command key and the
producers' key rings `sfc run` provisions: command authority and input authentication on) feeds
both tests: the app
connects to the bridge with the shipped layout, the plant starts, the app follows the run; then
it plays the run's bag from a URL
(served with HTTP Range support: tests/support/rangeserver.py) to its end. Each asserts from the
page's text that every plot shows values (its legend carries the latest value of each series),
that no panel is left waiting ("Waiting for next message", "Waiting for ... messages", "No
data"), that the diagnostics show authentication on (no "authentication OFF", the estimator's and
the MPC's input authentication ok), and that the app raised no error alert. The screenshots and
the page texts stay in the test's output folder (`<tmp>/screens/live.png`, `bag.png` and `.txt`;
the path is printed).

Needs the app (shared/lichtblick-web/lichtblick-web.tgz in the folder beside the checkout) and Chromium
(Debian: apt-get install chromium); skipped with the reason where either is missing.
"""
from __future__ import annotations

import datetime
import os
import re
import shutil
import tarfile
from pathlib import Path

import pytest
from conftest import ROOT
from support.browser import Browser, chromium_path, click_text
from support.rangeserver import RangeServer

from sfc_foxglove import layout as fl

APP_TGZ = Path(ROOT).parent / "shared" / "lichtblick-web" / "lichtblick-web.tgz"
STEPS = int(os.environ.get("SFC_BROWSER_STEPS", "100"))     # control steps of the run (case study 1)
PLANT_SETTLE_S = 45.0
WAITING = re.compile(r"Waiting for next message|Waiting for .{0,80}? messages|No data", re.S)
NUMBER = re.compile(r"^-?\d+(\.\d+)?(e[-+]?\d+)?$")
#: the roles sfc run provisions key rings for (sfc_experiments.api: the recorder's holds every
#: producer's key, to read the bag through)
AUTH_ROLES = ("plant", "estimator", "mpc", "recorder")
#: what the diagnostics panel shows of a node whose input authentication or command authority is off
AUTH_OFF = re.compile(r"authentication OFF|command authority OFF")
#: the consumers whose input authentication the diagnostics panel must show as on and clean
AUTH_ON_NODES = ("sfc_estimator", "sfc_mpc_node")

pytestmark = [
    pytest.mark.skipif(not APP_TGZ.is_file(), reason=f"the Lichtblick web app is not there ({APP_TGZ})"),
    pytest.mark.skipif(chromium_path() is None, reason="chromium is not installed (apt-get install chromium)"),
]


def plot_labels(doc: dict) -> dict:
    """Plot panel title -> the labels of its time series (each shows its latest value)."""
    out = {}
    for pid in fl.layout_panels(doc):
        cfg = doc["configById"][pid]
        if fl.panel_type(pid) == "Plot" and cfg.get("xAxisVal") == "timestamp":
            out[cfg["lichtblickPanelTitle"]] = [s["label"] for s in cfg["paths"]]
    return out


def missing_values(text: str, doc: dict) -> list:
    """The series labels (title: label) whose legend shows no number in the page text."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    missing = []
    for title, labels in plot_labels(doc).items():
        if title not in lines:
            missing.append(f"{title}: panel not shown")
            continue
        start = lines.index(title)
        block = lines[start + 1:start + 1 + 3 * len(labels) + 2]
        for label in labels:
            i = block.index(label) if label in block else -1
            if i < 0 or i + 1 >= len(block) or not NUMBER.match(block[i + 1]):
                missing.append(f"{title}: {label}")
    return missing


def problems(text: str, doc: dict, browser: Browser) -> list:
    out = [f"waiting panel: {m.group(0)!r}" for m in WAITING.finditer(text)]
    out += [f"authentication off: {m.group(0)!r}" for m in AUTH_OFF.finditer(text)]
    out += [f"{node}: its input authentication not shown as ok" for node in AUTH_ON_NODES
            if not re.search(rf"{node}: input authentication\s+input authentication ok", text)]
    out += [f"no value: {m}" for m in missing_values(text, doc)]
    out += [f"error alert: {a.text[:300]}" for a in browser.alerts if a.level == "error"]
    return out


def alerts_tab(browser: Browser, path) -> str:
    """The app's Alerts tab (sidebar): its text, kept at ``path``; '' when the tab is not found."""
    if not click_text(browser, "Alerts"):
        return ""
    browser.sleep(2)
    text = browser.screenshot(path)
    start = text.find("Alerts")
    return text[start:start + 2000]


def app_clock(ns: int) -> str:
    """The app's playback time display of a log time, to the second ('1970-01-01 2:07:30')."""
    d = datetime.datetime.fromtimestamp(ns // 10**9, datetime.timezone.utc)
    return f"{d:%Y-%m-%d} {d.hour % 12 or 12}:{d:%M:%S}"


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """The app unpacked with the shipped layout, served with Range support; (directory, URL)."""
    app = tmp_path_factory.mktemp("lichtblick")
    with tarfile.open(APP_TGZ) as tgz:
        tgz.extractall(app, filter="data")
    shutil.copy(fl.layout_path(), app / fl.LAYOUT_NAME)
    with RangeServer(app) as url:
        yield app, url


@pytest.fixture(scope="module")
def screens(tmp_path_factory):
    d = tmp_path_factory.mktemp("screens")
    print(f"\nscreenshots in {d}")
    return d


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """Case study 1's graph as `sfc run --live` starts it (sfc_contract.graph: bridge, recorder
    in sim time, estimator, MPC, plant; command authority and input authentication on: the
    command key and the producers' key rings provisioned per run as sfc_experiments does,
    sfc_contract.loop_auth.provision_keyrings), except that the plant -- which
    starts step 0 -- is started by the test once the app is connected (``start_plant()``): the
    app then sees the run from its first sample on a loaded machine too. The bridge keeps serving
    after the plant's last step until the module's tests are done."""
    from sfc_contract.authority import fresh_key_file
    from sfc_contract.graph import closed_loop_graph
    from sfc_contract.loop_auth import provision_keyrings
    from sfc_contract.scenario import load_scenario
    from sfc_foxglove.process import start_bridge
    from sfc_ros.launcher import Graph, allocate_domain, release_domain

    tmp = tmp_path_factory.mktemp("live_run")
    domain = allocate_domain()
    scenario = load_scenario("case_study_1").with_overrides(control_steps=STEPS)
    keys = tmp / "keys"
    keys.mkdir(mode=0o700)
    rings = provision_keyrings(str(keys), roles=AUTH_ROLES)
    spec = closed_loop_graph(scenario, "cqr", output_dir=str(tmp / "run"), record=True, live=True,
                             live_port=0, authority_key_file=fresh_key_file(str(keys / "authority.key")),
                             authority_keyrings=rings)
    for role in ("plant", "estimator", "mpc"):          # each producer and consumer has its ring
        assert spec.node(role).parameters["authority_keyring_file"] == rings[role], role
    state = {"bag": tmp / "run", "plant": None, "keyring": rings["recorder"]}
    try:
        with Graph(domain, str(tmp / "logs")) as graph:
            for node in spec.nodes:
                if node.role == "bridge":
                    _bridge, state["url"] = start_bridge(graph, **node.parameters)
                elif node.role != "plant":
                    graph.start_spec(node)

            def start_plant():
                # the app subscribes to the plant's topics once the bridge advertises them, i.e.
                # after the plant has started: a settle time before step 0 lets it see the run
                # from its start (a budget; nothing here depends on it)
                if state["plant"] is None:
                    state["plant"] = graph.start_spec(spec.node("plant"), startup_settle_s=PLANT_SETTLE_S)
                return state["plant"]

            def finish(timeout_s=900.0):
                """Wait for the plant's last step; then stop the graph (the recorder last)."""
                plant = start_plant()
                assert plant.wait(timeout=timeout_s) == 0, plant.tail()
                codes = graph.stop(last=spec.stop_last)
                assert codes.get("recorder") == 0, codes
                return codes

            state.update(start_plant=start_plant, finish=finish, graph=graph, logs=tmp / "logs")
            yield state
    finally:
        release_domain(domain)


def test_live_view_in_the_app_shows_every_panel(served, live_run, screens):
    app, url = served
    doc = fl.load_layout()
    page = f"{url}?ds=foxglove-websocket&ds.url={live_run['url']}&layoutUrl={url}{fl.LAYOUT_NAME}"
    with Browser() as b:
        b.open(page)
        # connected, the layout installed: the server's name shows, the plot panels are there
        connected = b.wait_for(lambda: "sfc_foxglove" in b.text() and "Topic graph" in b.text(),
                               timeout_s=180, poll_s=1.0)
        b.sleep(5)                                   # the user scripts compiled
        live_run["start_plant"]()
        found: list = []

        def ready():
            found[:] = problems(b.text(), doc, b)
            return not found

        b.wait_for(ready, timeout_s=300, poll_s=2.0)
        b.sleep(5)                                   # a few more steps drawn
        text = b.screenshot(screens / "live.png")
        left = problems(text, doc, b)
        alerts = list(b.alerts)
        tab = alerts_tab(b, screens / "live_alerts.png")
    assert connected, text[:3000]
    assert not left, f"{left}\n--- page text ---\n{text[:4000]}"
    assert not [a for a in alerts if a.level == "error"], alerts
    assert "rror" not in tab, tab


def _iso(ns: int) -> str:
    return datetime.datetime.fromtimestamp(ns / 1e9, datetime.timezone.utc).isoformat().replace("+00:00", "Z")


# slow (64 s): the live view in the app stays in the default suite; the bag played to its end runs in make test-all
@pytest.mark.slow
def test_recorded_bag_played_to_its_end_in_the_app(served, live_run, screens):
    from sfc_bags.reader import open_bag

    app, url = served
    live_run["finish"]()
    bag = open_bag(live_run["bag"])
    assert bag.complete
    mcap = next(live_run["bag"].glob("*.mcap"))
    shutil.copy(mcap, app / "run.mcap")
    end_ns = max(m.log_time_ns for m in bag.messages())
    # start near the end (the plots hold the whole bag), then play to the end at the layout's speed
    start = _iso(end_ns - 200 * 10**9)
    doc = fl.load_layout()
    page = f"{url}?ds=remote-file&ds.url={url}run.mcap&layoutUrl={url}{fl.LAYOUT_NAME}&time={start}"
    with Browser() as b:
        b.open(page)
        # the app preloads the whole bag for the plots (through the user scripts too): wait until
        # the clock shows the start position, then play
        b.wait_for(lambda: app_clock(end_ns - 200 * 10**9) in b.text(), timeout_s=240, poll_s=2.0)
        b.sleep(3)
        b.key(" ", "Space", 32)                      # play (the space bar)
        played = b.wait_for(lambda: app_clock(end_ns) in b.text(), timeout_s=240, poll_s=2.0)
        found: list = []

        def ready():
            found[:] = problems(b.text(), doc, b)
            return not found
        b.wait_for(ready, timeout_s=240, poll_s=2.0)
        text = b.screenshot(screens / "bag.png")
        left = problems(text, doc, b)
        alerts = list(b.alerts)
        tab = alerts_tab(b, screens / "bag_alerts.png")
    assert played, f"playback did not reach the end ({app_clock(end_ns)}):\n{text[:4000]}"
    assert not left, f"{left}\n--- page text ---\n{text[:4000]}"
    assert not [a for a in alerts if a.level == "error"], alerts
    assert "rror" not in tab, tab
