"""Screenshots for the README, taken in a real browser: headless Chromium (Debian ``chromium``).

What it takes, for the antenna and the tetrahedron:

- the live viewer: ``laserfold demo --live-port P`` runs the model on the simulated machine
  while rerun's web viewer (the page the operator opens) is photographed mid-run, once plain
  and once with the mouse over the predicted heat map (the tooltip reads °C);
- the review: ``laserfold review run.rrd --html F --plot F``; the HTML page photographed whole,
  the PNG copied as it is;
- the net drawing: ``laserfold net MODEL --svg F`` rendered by the browser.

Run it from the repository root: ``.venv/bin/python docs/screenshots.py [--models antenna,…]``.
It writes ``docs/<model>-live.png``, ``docs/<model>-live-hover.png``,
``docs/<model>-review-html.png``, ``docs/<model>-review.png`` and ``docs/<model>-net.png``.
Without chromium it says so and exits 2 (``tests/test_screenshots.py`` skips then).

Chromium is driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``: JSON
messages ending in a NUL byte on file descriptors 3 and 4), so nothing listens on a port and no
websocket library is needed. The viewer draws with WebGL, which a headless machine has only as
SwiftShader's software renderer (``--use-angle=swiftshader --enable-unsafe-swiftshader``).
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import functools
import http.server
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Any
from urllib.parse import quote

DOCS = Path(__file__).resolve().parent
BIN = Path(sys.executable).parent

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--hide-scrollbars",
    "--remote-debugging-pipe",
)


def chromium_path() -> str | None:
    """The Chromium executable on ``PATH``, or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


class Chromium:
    """A headless Chromium with one page, driven over the DevTools protocol on a pipe."""

    def __init__(self, width: int = 1600, height: int = 1000) -> None:
        exe = chromium_path()
        if exe is None:
            raise FileNotFoundError("chromium is not installed (apt-get install chromium)")
        self._profile = tempfile.TemporaryDirectory(prefix="laserfold-chromium-")
        to_chrome_r, self._to_chrome = os.pipe()
        self._from_chrome, from_chrome_w = os.pipe()

        def fds() -> None:
            # through free numbers first: either end may already be 3 or 4
            a, b = os.dup(to_chrome_r), os.dup(from_chrome_w)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self._proc = subprocess.Popen(
            [exe, *CHROMIUM_FLAGS, f"--user-data-dir={self._profile.name}", "about:blank"],
            # kept open past the child's fd clean-up, which runs after preexec_fn
            pass_fds=(3, 4),
            preexec_fn=fds,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._buffer = b""
        self._next_id = 0
        target = self._call("Target.createTarget", url="about:blank")["targetId"]
        self._session = self._call("Target.attachToTarget", targetId=target, flatten=True)[
            "sessionId"
        ]
        self.call("Page.enable")
        self.call(
            "Emulation.setDeviceMetricsOverride",
            width=width,
            height=height,
            deviceScaleFactor=1,
            mobile=False,
        )

    def _call(self, method: str, session: str | None = None, **params: Any) -> dict[str, Any]:
        self._next_id += 1
        message: dict[str, Any] = {"id": self._next_id, "method": method, "params": params}
        if session is not None:
            message["sessionId"] = session
        os.write(self._to_chrome, json.dumps(message).encode() + b"\0")
        while True:
            while b"\0" not in self._buffer:
                chunk = os.read(self._from_chrome, 1 << 20)
                if not chunk:
                    raise RuntimeError(f"chromium closed the pipe during {method}")
                self._buffer += chunk
            raw, self._buffer = self._buffer.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == self._next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        """One DevTools command on the page."""
        return self._call(method, self._session, **params)

    def goto(self, url: str, settle_s: float) -> None:
        """Open ``url`` and give the page ``settle_s`` to load and draw."""
        self.call("Page.navigate", url=url)
        time.sleep(settle_s)

    def screenshot_drawn(self, path: Path, min_bytes: int, timeout_s: float) -> Path:
        """A screenshot once the page has drawn something: the viewer's first frames are its
        empty shell (about 60 kB of PNG) until the recording has arrived, which takes longer
        the larger the recording and the busier the machine."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.screenshot(path)
            if path.stat().st_size >= min_bytes or time.monotonic() > deadline:
                return path
            time.sleep(3.0)

    def screenshot_settled(self, path: Path, min_bytes: int, timeout_s: float) -> Path:
        """A screenshot once the page has stopped changing (two shots 5 s apart alike, and
        drawn): a recording read from a file streams in over a minute or more, and the viewer
        follows it to its end (``run_view.blueprint``'s time panel)."""
        deadline = time.monotonic() + timeout_s
        before = b""
        while True:
            self.screenshot(path)
            now = path.read_bytes()
            done = now == before and len(now) >= min_bytes
            if done or time.monotonic() > deadline:
                return path
            before = now
            time.sleep(5.0)

    def click(self, x: float, y: float) -> None:
        for kind in ("mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=1)

    def hover(self, x: float, y: float, settle_s: float = 1.5) -> None:
        self.call("Input.dispatchMouseEvent", type="mouseMoved", x=x, y=y)
        time.sleep(settle_s)

    def screenshot(self, path: Path, full_page: bool = False) -> Path:
        """The page as a PNG at ``path`` (``full_page``: the whole document, not the window)."""
        params: dict[str, Any] = {"format": "png"}
        if full_page:
            size = self.call("Page.getLayoutMetrics")["cssContentSize"]
            params["clip"] = {"x": 0, "y": 0, "width": size["width"], "height": size["height"],
                              "scale": 1}  # fmt: skip
            params["captureBeyondViewport"] = True
        data = self.call("Page.captureScreenshot", **params)["data"]
        path.write_bytes(base64.b64decode(data))
        return path

    def screenshot_document(self, path: Path, scale: float) -> Path:
        """The document's own box (an SVG at its mm size) magnified ``scale`` times."""
        box = self.call(
            "Runtime.evaluate",
            expression="JSON.stringify(document.documentElement.getBoundingClientRect())",
            returnByValue=True,
        )["result"]["value"]
        rect = json.loads(box)
        clip = {"x": 0, "y": 0, "width": rect["width"], "height": rect["height"], "scale": scale}
        data = self.call("Page.captureScreenshot", format="png", clip=clip)["data"]
        path.write_bytes(base64.b64decode(data))
        return path

    def close(self) -> None:
        try:
            self._call("Browser.close")
        except (RuntimeError, OSError):
            pass
        try:
            self._proc.wait(10)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        os.close(self._to_chrome)
        os.close(self._from_chrome)
        self._profile.cleanup()

    def __enter__(self) -> Chromium:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def laserfold(*args: str) -> subprocess.CompletedProcess[str]:
    """``laserfold ARGS`` to completion (a failed job still prints its JSON, exit 1)."""
    return subprocess.run([str(BIN / "laserfold"), *args], capture_output=True, text=True)


#: a point on the viewer's (collapsed) time line about two thirds into the job, in the 1600 x
#: 1000 window: the bar runs from x = 294 to 1394 at y = 986
TIMELINE_MID_JOB = (294 + 0.7 * (1394 - 294), 986)


#: where the mouse goes on the predicted map: inside a face, off the outline (whose pick
#: would otherwise fill the tooltip)
HOVER = {"antenna": (205.0, 455.0)}


def _viewer_shots(
    browser: Chromium, model: str, url: str, live_after_s: float, live: bool
) -> list[Path]:
    """The viewer at ``url``: once drawn (``live``), or once the whole recording has been read
    (from a file), then with the mouse on the predicted heat map (the left map of the middle
    row in ``run_view.blueprint``'s layout)."""
    browser.goto(url, settle_s=live_after_s)
    path = DOCS / f"{model}-live.png"
    if live:
        shots = [browser.screenshot_drawn(path, 150_000, 120.0)]
    else:
        browser.screenshot_settled(path, 150_000, 240.0)
        # the viewer opens a finished file at its end, the sheet cooled: a moment mid-job
        browser.click(*TIMELINE_MID_JOB)
        time.sleep(8.0)
        shots = [browser.screenshot(path)]
    browser.hover(*HOVER.get(model, (0.12 * 1600, 0.52 * 1000)))
    shots.append(browser.screenshot(DOCS / f"{model}-live-hover.png"))
    # software WebGL takes a core the job's twin and camera need: leave the page now
    browser.goto("about:blank", settle_s=0.5)
    return shots


class _CorsFiles(http.server.SimpleHTTPRequestHandler):
    """Files of one directory, readable by a page of another origin (the viewer's port)."""

    def end_headers(self) -> None:
        self.send_header("Access-Control-Allow-Origin", "*")
        super().end_headers()

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002  (the base's name)
        pass


@contextlib.contextmanager
def _serve_file(rrd: Path, port: int) -> Iterator[str]:
    """The viewer's URL for ``rrd``: rerun's web viewer on ``port`` (its gRPC proxy on
    ``port + 1``, unused) and the file over HTTP on ``port + 2``, loopback only, analytics off.

    ``rerun --serve-web FILE`` would be simpler, but its page shows the welcome screen and never
    the file (rerun-io/rerun#9002, a regression from 0.23 on, still in 0.41); a web viewer opens
    an ``.rrd`` named by an HTTP URL in its ``url`` parameter, served with CORS headers
    (rerun.io/docs/howto/integrations/host-web-viewer).
    """
    from laserfold.controller.live_view import LiveView

    handler = functools.partial(_CorsFiles, directory=str(rrd.parent))
    files = http.server.ThreadingHTTPServer(("127.0.0.1", port + 2), handler)
    thread = threading.Thread(target=files.serve_forever, daemon=True)
    thread.start()
    try:
        with LiveView(port) as view:
            file_url = f"http://127.0.0.1:{port + 2}/{quote(rrd.name)}"
            yield f"http://127.0.0.1:{view.web_port}/?url={quote(file_url, safe='')}"
    finally:
        files.shutdown()
        files.server_close()


def shoot_model(
    browser: Chromium, model: str, port: int, live_after_s: float, time_scale: float, live: bool
) -> list[Path]:
    """Every screenshot of ``model``; returns the files written. ``live``: photograph the
    viewer while the demo runs (``--live-port``), else the finished recording served from
    its file (the same layout; on a loaded machine a large live job reaches the page late)."""
    from laserfold.controller.live_view import LiveView

    written = []
    with tempfile.TemporaryDirectory(prefix=f"laserfold-{model}-") as tmp:
        out = Path(tmp)
        argv = [str(BIN / "laserfold"), "demo", "--model", model, "-o", str(out), "--json"]
        if live:
            argv += ["--live-port", str(port), "--time-scale", str(time_scale)]
        demo = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        if live:
            deadline = time.monotonic() + 300
            while not (out / "run.rrd").exists() and time.monotonic() < deadline:
                time.sleep(0.5)  # planning first; the live view starts with the run
            written += _viewer_shots(browser, model, LiveView(port).web_url, live_after_s, True)
        stdout, stderr = demo.communicate(timeout=900)
        if not stdout.strip():
            raise RuntimeError(f"demo of {model} failed: {stderr.strip()[-500:]}")
        result = json.loads(stdout)
        print(f"{model}{', live' if live else ''}: job {result['state']}: {result['reason']}")
        if result["state"] != "completed":
            # software WebGL takes the cores the job's twin needs: on a loaded machine the guard
            # can trip (the twin learns of passes late); the review then shows a run made
            # without a browser drawing beside it
            again = laserfold("demo", "--model", model, "-o", str(out / "again"), "--json")
            result = json.loads(again.stdout)
            print(f"{model}, without the viewer: job {result['state']}: {result['reason']}")
        rrd = Path(result["rrd"])
        if not live:
            with _serve_file(rrd, port) as url:
                written += _viewer_shots(browser, model, url, live_after_s, False)
        html, plot = out / "review.html", DOCS / f"{model}-review.png"
        laserfold("review", str(rrd), "--html", str(html), "--plot", str(plot))
        written.append(plot)
        browser.goto(html.as_uri(), settle_s=2.0)
        written.append(browser.screenshot(DOCS / f"{model}-review-html.png", full_page=True))
        svg = out / "net.svg"
        laserfold("net", model, "--svg", str(svg))
        browser.goto(svg.as_uri(), settle_s=1.0)
        written.append(browser.screenshot_document(DOCS / f"{model}-net.png", scale=3.0))
    return written


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", default="tetrahedron,antenna")
    ap.add_argument(
        "--live", default="tetrahedron", help="models photographed live (the others from file)"
    )
    ap.add_argument("--port", type=int, default=9470, help="viewer port (and the next two)")
    ap.add_argument("--live-after", type=float, default=25.0, help="seconds into the run")
    ap.add_argument("--time-scale", type=float, default=3.0, help="demo's machine speed-up")
    args = ap.parse_args()
    if chromium_path() is None:
        print("screenshots: chromium is not installed (apt-get install chromium)", file=sys.stderr)
        raise SystemExit(2)
    with Chromium() as browser:
        for model in args.models.split(","):
            live = model in args.live.split(",")
            shots = shoot_model(browser, model, args.port, args.live_after, args.time_scale, live)
            for path in shots:
                print(f"wrote {path}")


if __name__ == "__main__":
    main()
