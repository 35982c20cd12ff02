"""Headless Chromium driven through its DevTools protocol (``websockets``), for the browser tests.

    with Browser(width=1600, height=1000) as b:
        b.open(url)
        b.wait_for(lambda: "Topic graph" in b.text(), timeout_s=60)
        b.screenshot("live.png")          # and live.txt: the page's text
        b.alerts                          # the app's player alerts (console 'Player alert')

``chromium_path()`` is the browser, or None where it is not installed (the tests then skip).
"""
from __future__ import annotations

import base64
import json
import os
import shutil
import socket
import subprocess
import tempfile
import time
import urllib.request
from dataclasses import dataclass

from websockets.sync.client import connect


def chromium_path():
    """The Chromium executable (Debian's package: ``chromium``), None when absent."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class ConsoleEntry:
    level: str            # 'error', 'warning', 'log', ...
    text: str


class Browser:
    def __init__(self, width: int = 1600, height: int = 1000):
        self.width, self.height = width, height
        self.console: list[ConsoleEntry] = []
        self.alerts: list[ConsoleEntry] = []        # the app's "Player alert" console entries
        self.exceptions: list[str] = []
        self._ids = 0

    # ------------------------------------------------------------------------ process
    def __enter__(self) -> "Browser":
        exe = chromium_path()
        if exe is None:
            raise RuntimeError("chromium is not installed")
        self._profile = tempfile.mkdtemp(prefix="sfc-chromium-")
        port = _free_port()
        self.proc = subprocess.Popen(
            [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
             "--no-first-run", "--no-default-browser-check", f"--remote-debugging-port={port}",
             f"--user-data-dir={self._profile}", f"--window-size={self.width},{self.height}",
             "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        target = None
        deadline = time.monotonic() + 30
        while target is None:
            if time.monotonic() > deadline or self.proc.poll() is not None:
                self._kill()
                raise RuntimeError("chromium did not start (DevTools endpoint not reachable)")
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=1) as r:
                    target = next((t for t in json.load(r) if t["type"] == "page"), None)
            except OSError:
                time.sleep(0.1)
        self.ws = connect(target["webSocketDebuggerUrl"], max_size=None, open_timeout=10, close_timeout=2,
                          legacy=True)
        self.call("Runtime.enable")
        self.call("Page.enable")
        self.call("Emulation.setDeviceMetricsOverride", width=self.width, height=self.height,
                  deviceScaleFactor=1, mobile=False)
        return self

    def __exit__(self, *exc):
        self._kill()               # first: a close handshake with a busy page can hang
        try:
            self.ws.close()
        except Exception:  # noqa: BLE001 - the browser is gone
            pass

    def _kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        shutil.rmtree(self._profile, ignore_errors=True)

    # ------------------------------------------------------------------------ protocol
    def call(self, method: str, timeout_s: float = 60.0, **params) -> dict:
        self._ids += 1
        my_id = self._ids
        self.ws.send(json.dumps({"id": my_id, "method": method, "params": params}))
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"DevTools call {method} not answered in {timeout_s} s")
            msg = json.loads(self.ws.recv(timeout=left))
            if msg.get("id") == my_id:
                if "error" in msg:
                    raise RuntimeError(f"DevTools {method}: {msg['error']}")
                return msg.get("result", {})
            self._event(msg)

    def _event(self, msg: dict) -> None:
        method = msg.get("method")
        if method == "Runtime.consoleAPICalled":
            p = msg["params"]
            parts = [_arg_text(a) for a in p.get("args", [])]
            entry = ConsoleEntry(p.get("type", ""), " ".join(parts))
            self.console.append(entry)
            if parts and parts[0] == "Player alert":
                self.alerts.append(entry)
        elif method == "Runtime.exceptionThrown":
            d = msg["params"].get("exceptionDetails", {})
            self.exceptions.append(d.get("exception", {}).get("description") or d.get("text", ""))

    # ------------------------------------------------------------------------ page
    def open(self, url: str) -> None:
        self.call("Page.navigate", url=url)

    def evaluate(self, expression: str):
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        return r.get("result", {}).get("value")

    def text(self) -> str:
        """The page's text and, after it, the values of its input fields (the app's playback
        clock is one), one a line."""
        return self.evaluate("(document.body ? document.body.innerText : '') + '\\n' + "
                             "Array.from(document.querySelectorAll('input')).map((i) => i.value).join('\\n')") or ""

    def wait_for(self, predicate, timeout_s: float, poll_s: float = 1.0) -> bool:
        """Poll ``predicate()`` until it is true (True) or the time is up (False)."""
        deadline = time.monotonic() + timeout_s
        while True:
            if predicate():
                return True
            if time.monotonic() > deadline:
                return False
            time.sleep(poll_s)

    def sleep(self, seconds: float) -> None:
        """Wait while handling the page's events (console entries are collected meanwhile)."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.evaluate("1")
            time.sleep(min(0.5, max(0.0, deadline - time.monotonic())))

    def key(self, key: str, code: str, key_code: int) -> None:
        """Press and release one key (e.g. the space bar: play / pause in the app)."""
        for kind in ("keyDown", "keyUp"):
            self.call("Input.dispatchKeyEvent", type=kind, key=key, code=code,
                      windowsVirtualKeyCode=key_code, nativeVirtualKeyCode=key_code)

    def screenshot(self, path) -> str:
        """PNG of the page at ``path`` and its text next to it (``.txt``); returns the text."""
        shot = self.call("Page.captureScreenshot", format="png")
        with open(path, "wb") as f:
            f.write(base64.b64decode(shot["data"]))
        text = self.text()
        with open(os.path.splitext(str(path))[0] + ".txt", "w", encoding="utf-8") as f:
            f.write(text)
        return text


def _arg_text(arg: dict) -> str:
    if "value" in arg:
        return str(arg["value"])
    preview = arg.get("preview")
    if preview and preview.get("properties"):
        return "{" + ", ".join(f"{p['name']}: {p.get('value', '')}" for p in preview["properties"]) + "}"
    return str(arg.get("description", ""))



#: JavaScript: click the first tab / button whose text (a count badge left out) is the argument
CLICK_TEXT_JS = """(label) => {
  const all = Array.from(document.querySelectorAll('[role=tab], button'));
  const el = all.find((e) => e.textContent.trim().replace(/\\d+$/, '').trim() === label);
  if (!el) return false;
  el.click();
  return true;
}"""


def click_text(browser: Browser, label: str) -> bool:
    """Click the tab or button showing ``label`` (e.g. the app's 'Alerts' sidebar tab)."""
    return bool(browser.evaluate(f"({CLICK_TEXT_JS})({json.dumps(label)})"))
