"""Headless Chromium driven over its DevTools protocol: load a page, take screenshots.

For the viewer's static images (``nudge view FILE --screenshot PNG``) and its browser test.
Chromium is Debian's ``chromium`` package (scripts/install_chromium.sh). It runs with
:data:`FLAGS`: headless, no sandbox, no GPU (WebGL through SwiftShader), nothing fetched
from the network on its own, and a fresh profile per :class:`Browser`. The DevTools
client is ``websockets``' (a dependency of viser, the ``viz`` extra); images are decoded
with Pillow.
"""

from __future__ import annotations

import base64
import io
import json
import shutil
import socket
import subprocess
import tempfile
import time
import urllib.request

import numpy as np

__all__ = ["FLAGS", "Browser", "chromium", "free_port", "hue_pixels", "settled", "screenshot"]

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--enable-unsafe-swiftshader", "--use-angle=swiftshader")


def chromium() -> str | None:
    """The Chromium executable, or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Browser:
    """One headless Chromium showing ``url`` (a context manager); :meth:`screenshot` -> RGB ``[h, w, 3]``."""

    def __init__(self, url: str, size=(1000, 750), timeout: float = 60.0) -> None:
        from websockets.sync.client import connect

        self.profile = tempfile.mkdtemp(prefix="nudge-chromium-")
        port = free_port()
        self.proc = subprocess.Popen([chromium(), *FLAGS, f"--user-data-dir={self.profile}",
                                      f"--remote-debugging-port={port}", f"--window-size={size[0]},{size[1]}", url],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline, ws_url = time.monotonic() + timeout, None
        while ws_url is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json", timeout=2) as r:
                    pages = [t for t in json.load(r) if t.get("type") == "page"]
                ws_url = pages[0]["webSocketDebuggerUrl"] if pages else None
            except OSError:
                pass
            if ws_url is None:
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    self.close()
                    raise RuntimeError("Chromium's DevTools endpoint did not come up")
                time.sleep(0.3)
        self.ws = connect(ws_url, max_size=None, open_timeout=timeout).__enter__()  # closed in close()
        self._id = 0

    def call(self, method: str, **params) -> dict:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv(timeout=120))
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg["result"]

    def hide_notifications(self) -> None:
        """Remove the page's pop-up notifications (viser's "software WebGL" notice) from the picture."""
        self.call("Runtime.evaluate", expression="document.querySelectorAll('.mantine-Notification-root, "
                                                  "[class*=Notification]').forEach(e => e.remove())")

    def screenshot(self) -> np.ndarray:
        from PIL import Image

        png = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))

    def close(self) -> None:
        if getattr(self, "ws", None) is not None:
            self.ws.close()
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        shutil.rmtree(self.profile, ignore_errors=True)

    def __enter__(self) -> "Browser":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def hue_pixels(img: np.ndarray, rgb, tol: int = 45) -> int:
    """Pixels whose colour is ``rgb`` shaded: the same channel order and gaps within ``tol``
    after scaling the brightest channel to the reference's (lighting darkens or brightens)."""
    x = img.astype(float)
    ref = np.asarray(rgb, dtype=float)
    scale = ref.max() / np.maximum(x.max(-1, keepdims=True), 1.0)
    shaded = np.clip(x * scale, 0, 255)
    close = np.abs(shaded - ref).max(-1) < tol
    return int((close & (x.max(-1) > 60)).sum())


def settled(browser: Browser, until=lambda img: True, timeout: float = 90.0, pause: float = 1.0) -> np.ndarray:
    """Screenshots until ``until(img)`` holds and two in a row agree (the page has drawn),
    or ``timeout`` seconds pass; the last one."""
    deadline, last = time.monotonic() + timeout, None
    while True:
        img = browser.screenshot()
        if until(img) and last is not None and np.array_equal(img, last):
            return img
        if time.monotonic() > deadline:
            return img
        last = img
        time.sleep(pause)


def screenshot(url: str, path, size=(1000, 700), timeout: float = 90.0):
    """Load ``url`` in headless Chromium, wait until it has drawn, save a PNG at ``path``."""
    from pathlib import Path

    from PIL import Image

    if chromium() is None:
        raise OSError("headless Chromium is not installed: run scripts/install_chromium.sh (Debian's chromium)")
    with Browser(url, size=size, timeout=timeout) as b:
        settled(b, timeout=timeout)
        b.hide_notifications()
        img = settled(b, timeout=10.0)
    path = Path(path)
    Image.fromarray(img).save(path)
    return path
