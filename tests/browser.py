"""Headless Chromium for the page tests: found (or installed with apt-get as root), driven over
the DevTools protocol on a pipe (``--remote-debugging-pipe``: fd 3 in, fd 4 out, NUL-separated
JSON), so a test can load a page, click it like a user and take screenshots with no extra
dependency."""

from __future__ import annotations

import base64
import io
import json
import os
import select
import shutil
import subprocess
import time

import pytest

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"]


def chromium() -> str:
    """Path of a Chromium executable; skips the test when there is none and none can be installed."""
    path = shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None)
    if path:
        return path
    if hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("apt-get"):
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        try:
            subprocess.run(["apt-get", "update"], check=True, capture_output=True, env=env, timeout=300)
            subprocess.run(["apt-get", "install", "-y", "chromium"], check=True, capture_output=True, env=env,
                           timeout=600)
        except (subprocess.SubprocessError, OSError) as e:
            pytest.skip(reason=f"chromium is missing and could not be installed with apt-get: {e}")
        path = shutil.which("chromium")
        if path:
            return path
    pytest.skip(reason="chromium is missing and cannot be installed here (needs root and apt-get)")


class Browser:
    """One headless Chromium and one page, over the DevTools protocol."""

    def __init__(self, profile, width: int = 1400, height: int = 800, timeout: float = 120.0):
        to_child, self._w = os.pipe()   # commands: we write, Chromium reads fd 3
        self._r, from_child = os.pipe()  # replies and events: Chromium writes fd 4

        def fds():  # in the child, before exec
            os.dup2(to_child, 3)
            os.dup2(from_child, 4)

        self.timeout = timeout
        self.log = open(os.path.join(profile, "chromium.log"), "wb") if os.path.isdir(profile) else subprocess.DEVNULL
        self.proc = subprocess.Popen([chromium(), *FLAGS, "--remote-debugging-pipe", f"--window-size={width},{height}",
                                      f"--user-data-dir={profile}", "about:blank"],
                                     stdin=subprocess.DEVNULL, stdout=self.log, stderr=self.log,
                                     close_fds=False, preexec_fn=fds)
        os.close(to_child)
        os.close(from_child)
        self._buf, self._id, self.events = b"", 0, []
        target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        self.session = self.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        self.send("Page.enable", session=self.session)
        self.send("Runtime.enable", session=self.session)

    # --- protocol
    def _recv(self) -> dict:
        deadline = time.monotonic() + self.timeout
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._r], [], [], left)[0]:
                raise TimeoutError(f"no reply from Chromium in {self.timeout:g} s")
            chunk = os.read(self._r, 1 << 20)
            if not chunk:
                raise RuntimeError(f"Chromium exited (status {self.proc.poll()})")
            self._buf += chunk
        msg, self._buf = self._buf.split(b"\0", 1)
        return json.loads(msg)

    def send(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        while True:
            m = self._recv()
            if m.get("id") == self._id:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})
            self.events.append(m)

    def page(self, method: str, params: dict | None = None) -> dict:
        return self.send(method, params, self.session)

    # --- what a test does
    def open(self, url: str) -> None:
        """Navigate and wait for the load event."""
        self.page("Page.navigate", {"url": url})
        deadline = time.monotonic() + self.timeout
        while not any(e.get("method") == "Page.loadEventFired" for e in self.events):
            if time.monotonic() > deadline:
                raise TimeoutError(f"{url} did not load in {self.timeout:g} s")
            self.events.append(self._recv())

    def eval(self, expression: str):
        r = self.page("Runtime.evaluate", {"expression": expression, "returnByValue": True, "awaitPromise": True})
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression!r}: {r['exceptionDetails']}")
        return r["result"].get("value")

    def wait_for(self, expression: str, timeout: float = 30.0):
        """Poll a JS expression until it is truthy (a deadline, not a fixed sleep)."""
        deadline = time.monotonic() + timeout
        while True:
            value = self.eval(expression)
            if value:
                return value
            if time.monotonic() > deadline:
                raise TimeoutError(f"{expression!r} stayed falsy for {timeout:g} s")
            time.sleep(0.05)

    def click(self, x: float, y: float) -> None:
        """A left click at page coordinates, as the mouse makes it."""
        for kind in ("mouseMoved", "mousePressed", "mouseReleased"):
            self.page("Input.dispatchMouseEvent", {"type": kind, "x": x, "y": y, "button": "left", "clickCount": 1})

    def screenshot(self):
        """The viewport as an (h, w, 3) float array in [0, 1]."""
        import matplotlib.image

        png = base64.b64decode(self.page("Page.captureScreenshot", {"format": "png"})["data"])
        return matplotlib.image.imread(io.BytesIO(png), format="png")[..., :3]

    def errors(self) -> list[str]:
        """Uncaught exceptions and console errors seen so far."""
        out = []
        for e in self.events:
            if e.get("method") == "Runtime.exceptionThrown":
                out.append(str(e["params"]["exceptionDetails"].get("exception", {}).get("description", e)))
            elif e.get("method") == "Runtime.consoleAPICalled" and e["params"].get("type") == "error":
                out.append(" ".join(str(a.get("value", a.get("description", ""))) for a in e["params"]["args"]))
        return out

    def close(self) -> None:
        try:
            self.send("Browser.close")
        except (RuntimeError, TimeoutError, OSError):
            pass
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._w)
        os.close(self._r)
        if self.log is not subprocess.DEVNULL:
            self.log.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
