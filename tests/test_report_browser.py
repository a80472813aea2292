"""Load the report in headless Chromium over the DevTools protocol (pipe transport, no extra package).

Asserts: no console errors or exceptions, no network request besides the page itself,
every variant and sequence in the table, every figure rendered with a non-empty box;
saves a full-page screenshot under reports/.
"""

import base64
import fcntl
import json
import os
import select
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from kiss_imu.config.evaluate import ReportParams
from kiss_imu.io.artifacts import write_text
from kiss_imu.report.build import build_report
from test_report import SEQS, VARIANTS, load_all, write_synthetic

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
REPORTS = Path(__file__).resolve().parent.parent / "reports"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--remote-debugging-pipe"]


class Cdp:
    """Chrome DevTools protocol over --remote-debugging-pipe: JSON messages separated by NUL, fds 3 (in) / 4 (out)."""

    def __init__(self, user_data_dir: Path):
        to_child_r, self._w = os.pipe()
        self._r, from_child_w = os.pipe()

        def fds_3_and_4():  # runs in the child before exec
            a = fcntl.fcntl(to_child_r, fcntl.F_DUPFD, 10)
            b = fcntl.fcntl(from_child_w, fcntl.F_DUPFD, 10)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen([CHROMIUM, *FLAGS, f"--user-data-dir={user_data_dir}", "about:blank"],
                                     preexec_fn=fds_3_and_4, close_fds=False,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(to_child_r)
        os.close(from_child_w)
        self._buf = b""
        self._id = 0
        self.events: list[dict] = []

    def _read_message(self, deadline: float) -> dict:
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("no DevTools message before the deadline")
            ready, _, _ = select.select([self._r], [], [], left)
            if ready:
                chunk = os.read(self._r, 1 << 20)
                if not chunk:
                    raise ConnectionError("Chromium closed the DevTools pipe")
                self._buf += chunk
        msg, self._buf = self._buf.split(b"\0", 1)
        return json.loads(msg)

    def send(self, method: str, params: dict | None = None, session: str | None = None, timeout: float = 30.0):
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            reply = self._read_message(deadline)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            self.events.append(reply)

    def wait_event(self, method: str, timeout: float = 30.0) -> dict:
        deadline = time.monotonic() + timeout
        for e in self.events:
            if e.get("method") == method:
                return e
        while True:
            e = self._read_message(deadline)
            self.events.append(e)
            if e.get("method") == method:
                return e

    def close(self):
        try:
            self.send("Browser.close", timeout=5)
        except (RuntimeError, TimeoutError, ConnectionError, OSError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._r)
        os.close(self._w)


CHECK_JS = """
(() => {
  const table = document.getElementById('metrics-table');
  const variants = [...table.querySelectorAll('span.variant')].map(e => e.textContent);
  const sequences = [...table.querySelectorAll('th.seq')].map(e => e.dataset.sequence);
  const figs = [...document.querySelectorAll('svg.figure')].map(s => {
    const r = s.getBoundingClientRect();
    const drawn = s.querySelectorAll('polyline, rect, circle, path').length;
    return {id: s.dataset.figure, w: r.width, h: r.height, drawn: drawn,
            bbox: s.getBBox().width * s.getBBox().height};
  });
  return {variants, sequences, figs, missing: document.querySelectorAll('.missing').length};
})()
"""


@pytest.mark.slow
def test_report_in_headless_chromium(tmp_path):
    root = tmp_path / "artifacts"
    seqs = write_synthetic(root)
    sequences, datasets, run = load_all(root, seqs)
    report = build_report(sequences, datasets, run, VARIANTS, ReportParams())
    page = write_text(report.html, tmp_path / "index.html").resolve()
    url = page.as_uri()

    cdp = Cdp(tmp_path / "profile")
    try:
        target = cdp.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = cdp.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime", "Log", "Network"):
            cdp.send(f"{domain}.enable", session=session)
        cdp.send("Emulation.setDeviceMetricsOverride",
                 {"width": 1400, "height": 900, "deviceScaleFactor": 1, "mobile": False}, session=session)
        cdp.events.clear()
        cdp.send("Page.navigate", {"url": url}, session=session)
        cdp.wait_event("Page.loadEventFired")
        result = cdp.send("Runtime.evaluate", {"expression": CHECK_JS, "returnByValue": True},
                          session=session)["result"]["value"]
        height = cdp.send("Page.getLayoutMetrics", session=session)["cssContentSize"]["height"]
        cdp.send("Emulation.setDeviceMetricsOverride",
                 {"width": 1400, "height": int(min(height, 16000)), "deviceScaleFactor": 1, "mobile": False},
                 session=session)
        shot = cdp.send("Page.captureScreenshot", {"format": "png"}, session=session)["data"]
        # Late console messages or requests (e.g. a deferred favicon) arrive as events; give them a moment.
        cdp.send("Runtime.evaluate", {"expression": "1"}, session=session)
    finally:
        cdp.close()

    events = cdp.events
    errors = [e for e in events if e.get("method") == "Runtime.exceptionThrown"
              or (e.get("method") == "Runtime.consoleAPICalled" and e["params"]["type"] in ("error", "assert"))
              or (e.get("method") == "Log.entryAdded" and e["params"]["entry"]["level"] == "error")]
    assert errors == []
    requests = [e["params"]["request"]["url"] for e in events if e.get("method") == "Network.requestWillBeSent"]
    assert requests == [url]  # the page itself, nothing else

    assert result["variants"] == VARIANTS
    assert result["sequences"] == list(SEQS)
    assert result["missing"] == 0
    figs = {f["id"]: f for f in result["figs"]}
    assert len(figs) == 16  # 12 + the gyro and accelerometer bias plots of both sequences
    for fid, f in figs.items():
        assert f["w"] > 100 and f["h"] > 100 and f["drawn"] >= 3 and f["bbox"] > 0, fid

    png = base64.b64decode(shot)
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 50_000
    REPORTS.mkdir(exist_ok=True)
    (REPORTS / "report_screenshot.png").write_bytes(png)
