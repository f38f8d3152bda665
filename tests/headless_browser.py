"""Open a page in headless Chromium and report what a user would see: a screenshot and the console's errors.

Spoken over the Chrome DevTools Protocol (a websocket; the `websockets` package is already a dependency), so
JavaScript exceptions and `console.error` calls are told apart from ordinary logging. Used by the tests of
the meshcat page (`lego-min toys` writes scene.html) and the pipeline's report.html.

Chromium is Debian's `chromium` package (`scripts/setup_system.sh` installs it when missing).
"""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from lego_min.errors import NotReadyError

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


@dataclass
class PageReport:
    """What the page showed: a PNG screenshot and every console error or uncaught exception, in order."""

    png: bytes
    errors: list[str] = field(default_factory=list)
    messages: list[str] = field(default_factory=list)  # every console message, errors included


def find_browser() -> str | None:
    """The Chromium executable: $LEGO_CHROMIUM, else the first of BROWSERS on PATH."""
    explicit = os.environ.get("LEGO_CHROMIUM")
    if explicit:
        return explicit
    return next((path for path in map(shutil.which, BROWSERS) if path), None)


def open_page(url_or_path: str | Path, width: int = 800, height: int = 600, settle_s: float = 3.0,
              timeout_s: float = 60.0) -> PageReport:
    """Load a page (a URL or a local file) in headless Chromium, wait `settle_s` after its load event for the
    drawing to finish, and return its screenshot and console errors."""
    from websockets.sync.client import connect

    browser = find_browser()
    if browser is None:
        raise NotReadyError("no Chromium found: install Debian's `chromium` package (scripts/setup_system.sh does) "
                            "or point LEGO_CHROMIUM at a Chrome/Chromium executable.")
    url = str(url_or_path)
    if "://" not in url:
        url = Path(url).resolve().as_uri()
    # ignore_cleanup_errors: a renderer that outlives the kill by a moment may still write into the profile
    with tempfile.TemporaryDirectory(prefix="lego-chromium-", ignore_cleanup_errors=True) as profile:
        process = subprocess.Popen(
            [browser, "--headless=new", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
             "--use-angle=swiftshader", "--no-first-run", "--remote-debugging-port=0", f"--user-data-dir={profile}",
             f"--window-size={width},{height}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            start_new_session=True,  # its own process group: the renderer and GPU processes go down with it
        )
        try:
            endpoint = _devtools_endpoint(process, timeout_s)
            with connect(_page_target(endpoint, timeout_s), max_size=None, open_timeout=timeout_s) as ws:
                return _load_and_capture(ws, url, width, height, settle_s, timeout_s)
        finally:
            _stop(process)


def _stop(process: subprocess.Popen) -> None:
    """Kill Chromium's whole process group and wait for the browser process."""
    import signal

    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    process.wait()
    time.sleep(0.2)  # the children's exits are not waited for (they are not ours); give them a moment


def _devtools_endpoint(process: subprocess.Popen, timeout_s: float) -> str:
    """Chromium prints 'DevTools listening on ws://127.0.0.1:PORT/devtools/browser/ID' once it is ready."""
    deadline = time.monotonic() + timeout_s
    seen = []
    while time.monotonic() < deadline:
        line = process.stderr.readline()
        if not line and process.poll() is not None:
            break
        seen.append(line)
        found = re.search(r"DevTools listening on (ws://\S+)", line)
        if found:
            return found.group(1)
    raise RuntimeError(f"Chromium did not start its DevTools endpoint; it printed:\n{''.join(seen[-20:])}")


def _page_target(browser_endpoint: str, timeout_s: float) -> str:
    """The websocket of the browser's first page (the about:blank tab it opened)."""
    import urllib.request

    port = re.search(r"ws://[^:]+:(\d+)/", browser_endpoint).group(1)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=timeout_s) as reply:
            pages = [t for t in json.loads(reply.read()) if t.get("type") == "page"]
        if pages:
            return pages[0]["webSocketDebuggerUrl"]
        time.sleep(0.1)
    raise RuntimeError("Chromium opened no page")


def _load_and_capture(ws, url: str, width: int, height: int, settle_s: float, timeout_s: float) -> PageReport:
    counter = iter(range(1, 10**9))
    messages: list[str] = []
    errors: list[str] = []

    def handle_event(event: dict) -> None:
        method, params = event.get("method"), event.get("params", {})
        if method == "Runtime.consoleAPICalled":
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in params.get("args", []))
            messages.append(f"console.{params.get('type')}: {text}")
            if params.get("type") in ("error", "assert"):
                errors.append(messages[-1])
        elif method == "Runtime.exceptionThrown":
            details = params.get("exceptionDetails", {})
            text = details.get("exception", {}).get("description") or details.get("text", "exception")
            messages.append(f"uncaught: {text}")
            errors.append(messages[-1])
        elif method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
            entry = params["entry"]
            messages.append(f"{entry.get('source')}: {entry.get('text')} {entry.get('url', '')}".strip())
            errors.append(messages[-1])

    def call(method: str, **params) -> dict:
        ident = next(counter)
        ws.send(json.dumps({"id": ident, "method": method, "params": params}))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            reply = json.loads(ws.recv(timeout=timeout_s))
            if reply.get("id") == ident:
                if "error" in reply:
                    raise RuntimeError(f"DevTools {method}: {reply['error']}")
                return reply.get("result", {})
            handle_event(reply)
        raise TimeoutError(f"DevTools {method}: no reply in {timeout_s} s")

    def drain(seconds: float, until: str | None = None) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                event = json.loads(ws.recv(timeout=max(0.01, deadline - time.monotonic())))
            except TimeoutError:
                return
            handle_event(event)
            if until is not None and event.get("method") == until:
                return

    for domain in ("Runtime.enable", "Log.enable", "Page.enable"):
        call(domain)
    call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)
    call("Page.navigate", url=url)
    drain(timeout_s, until="Page.loadEventFired")
    drain(settle_s)
    png = base64.b64decode(call("Page.captureScreenshot", format="png")["data"])
    return PageReport(png=png, errors=errors, messages=messages)
