"""A headless Chromium driven over the DevTools protocol on a pipe (no port, no extra package).

:func:`render` opens one page and returns its screenshot, the value of a
JavaScript expression evaluated on the loaded DOM, and every request the page
made (``Network.requestWillBeSent``: the document, its images, anything it
fetches). Chromium's own background traffic (updates, accounts) is not the
page's and is not listed. Every wait is bounded; the browser is ended by its
pid.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import select
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: Debian's package is ``chromium``; other systems name it differently
CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def chromium() -> str | None:
    for name in CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


@dataclass
class Page:
    png: bytes
    value: Any
    requests: list[str] = field(default_factory=list)


class _Pipe:
    def __init__(self, proc: subprocess.Popen, to_browser: int, from_browser: int, deadline: float) -> None:
        self.proc, self.w, self.r, self.deadline = proc, to_browser, from_browser, deadline
        self.buf = b""
        self.next_id = 0
        self.events: list[dict[str, Any]] = []

    def _read_one(self) -> dict[str, Any]:
        while b"\0" not in self.buf:
            left = self.deadline - time.monotonic()
            if left <= 0 or self.proc.poll() is not None:
                raise TimeoutError("chromium did not answer in time" if left <= 0 else "chromium exited")
            ready, _, _ = select.select([self.r], [], [], min(left, 1.0))
            if ready:
                chunk = os.read(self.r, 1 << 20)
                if not chunk:
                    raise RuntimeError("chromium closed the pipe")
                self.buf += chunk
        raw, self.buf = self.buf.split(b"\0", 1)
        return json.loads(raw)

    def call(self, method: str, params: dict[str, Any] | None = None, session: str | None = None) -> dict[str, Any]:
        self.next_id += 1
        msg: dict[str, Any] = {"id": self.next_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self.w, json.dumps(msg).encode() + b"\0")
        while True:
            reply = self._read_one()
            if reply.get("id") == self.next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            self.events.append(reply)

    def wait_event(self, method: str) -> dict[str, Any]:
        for i, ev in enumerate(self.events):
            if ev.get("method") == method:
                return self.events.pop(i)
        while True:
            ev = self._read_one()
            if ev.get("method") == method:
                return ev
            self.events.append(ev)


def render(url: str, expression: str, *, width: int = 1100, height: int = 1400, timeout_s: float = 60.0) -> Page:
    """Load ``url`` in headless Chromium; its screenshot, ``expression``'s value and the page's requests."""
    exe = chromium()
    if exe is None:
        raise FileNotFoundError("no chromium on PATH")
    profile = tempfile.mkdtemp(prefix="report-browser-")
    to_r, to_w = os.pipe()  # we write, the browser reads on fd 3
    from_r, from_w = os.pipe()  # the browser writes on fd 4, we read
    cmd = [
        exe,
        "--headless",
        "--remote-debugging-pipe",
        "--no-sandbox",
        "--disable-gpu",
        "--no-first-run",
        "--no-default-browser-check",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-extensions",
        f"--user-data-dir={profile}",
        "--hide-scrollbars",
        "about:blank",
    ]

    # the browser's ends moved above the low fds first, so that the dup2 onto 3 and 4 cannot clobber them
    hi_r, hi_w = fcntl.fcntl(to_r, fcntl.F_DUPFD, 100), fcntl.fcntl(from_w, fcntl.F_DUPFD, 100)
    os.close(to_r)
    os.close(from_w)

    def fds() -> None:
        os.dup2(hi_r, 3)
        os.dup2(hi_w, 4)

    proc = subprocess.Popen(
        cmd,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        preexec_fn=fds,  # only dup2 before exec
        pass_fds=(3, 4, hi_r, hi_w),
    )
    os.close(hi_r)
    os.close(hi_w)
    pipe = _Pipe(proc, to_w, from_r, time.monotonic() + timeout_s)
    try:
        target = pipe.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = pipe.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        pipe.call("Network.enable", session=session)
        pipe.call("Page.enable", session=session)
        pipe.call(
            "Emulation.setDeviceMetricsOverride",
            {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False},
            session=session,
        )
        pipe.call("Page.navigate", {"url": url}, session=session)
        pipe.wait_event("Page.loadEventFired")
        value = pipe.call("Runtime.evaluate", {"expression": expression, "returnByValue": True}, session=session)[
            "result"
        ].get("value")
        shot = pipe.call("Page.captureScreenshot", {"format": "png"}, session=session)["data"]
        requests = [
            ev["params"]["request"]["url"]
            for ev in pipe.events
            if ev.get("method") == "Network.requestWillBeSent" and ev.get("sessionId") == session
        ]
        try:
            pipe.call("Browser.close")
        except (RuntimeError, TimeoutError):
            pass
        return Page(base64.b64decode(shot), value, requests)
    finally:
        os.close(to_w)
        os.close(from_r)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        shutil.rmtree(profile, ignore_errors=True)


def is_blank(png: bytes) -> bool:
    """Whether a screenshot is (nearly) one colour."""
    import io

    import matplotlib.image as mpimg
    import numpy as np

    img = mpimg.imread(io.BytesIO(png), format="png")[..., :3]
    distinct = np.unique((img.reshape(-1, 3) * 255).astype(np.uint8), axis=0)
    not_white = float(np.mean(np.any(img < 0.9, axis=-1)))
    return len(distinct) < 16 or not_white < 0.02


def save(png: bytes, path: Path) -> None:
    path.write_bytes(png)
