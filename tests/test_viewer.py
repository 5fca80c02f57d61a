"""A served run, and a finished log, opened in a real browser: rerun's web viewer draws everything ciddp logs.

The file reading back right does not mean the viewer draws it: strips typed with nullable points
read back the same and were drawn as nothing (issue 22), with only a warning in the viewer's
console. So: `ciddp run --serve` as a user runs it, the link it prints opened in headless Chromium
(and a finished .rrd served by `rerun --serve-web`)
(software GL, SwiftShader), the console read for any warning about the data, and the screenshot
looked at where the leg and its planned foot path are drawn. The screenshot is kept as
<tmp_path>/viewer.png, the console as viewer.console.txt (pytest's tmp_path; its path is in
every failure message).

Needs Chromium (`apt-get install chromium`, at /usr/bin/chromium or on PATH) and Playwright
(`pip install playwright`, in the test extra). Never `playwright install`: the browser is the
system's. Skips, saying which is missing, without them.
"""

import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from urllib.parse import quote

import numpy as np
import pytest
from PIL import Image

from test_live import RERUN, free_port, url, wait_for_port

REPO_ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMIUM_ARGS = ["--no-sandbox",                  # CI runs as root, where Chromium's sandbox refuses
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]  # WebGL without a GPU
VIEWPORT = {"width": 1280, "height": 800}         # the pixel regions below are fractions of it

# Console lines about this machine, not about the data: no GPU (software GL; no WebGPU adapter, so
# WebGL), no network (rerun's examples list on the welcome page), and the web backend's notes on
# native window commands and its own start-up. Anything else warned or errored fails the test.
ENVIRONMENT = ("Software rasterizer", "No available adapters", "Unhandled egui viewport command",
               "Failed to load examples", "net::ERR_NAME_NOT_RESOLVED",
               "using deprecated parameters for the initialization function",
               'values for "notebook" query', 'values for "persist" query')

# Where the hopper's leg and its planned foot path are, as fractions of the viewport: in the 3D
# view (left of the plots, beside rerun's side panels), between the base box and the foot's
# labels, with the first camera on the robot (Drawing.eye). Only the leg (a strip, [30, 30, 30])
# is dark there, a vertical line ~140 px tall; only the foot's plan (a strip, [200, 60, 40]) red,
# along it: the force arrow is orange. Shapes, not counts: rerun's loading logo (black, red and
# blue, ~30 px tall) sits in the same region and had passed a count of dark and red pixels.
LEG_REGION = (slice(int(0.375 * 800), int(0.55 * 800)), slice(int(0.234 * 1280), int(0.445 * 1280)))
MIN_LEG_ROWS = 100       # dark pixels in the leg's column (the logo: 16)
MIN_PLAN_PIXELS = 15     # red pixels within PLAN_BAND px of the leg's column (~36 drawn)
PLAN_BAND = 8
RUN = ["run", "hop_in_place", "--plant", "model", "--duration", "0.5"]
LOAD_TIMEOUT_S = 120.0   # wall s for the viewer to load and draw (a wasm viewer on software GL, a busy machine)

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(CHROMIUM is None, reason="no Chromium installed (apt-get install chromium)"),
]


def _lines(stream) -> queue.Queue:
    """The stream's lines as they come, read by a thread: waiting on them then has a deadline."""
    lines: queue.Queue = queue.Queue()

    def read():
        for line in stream:
            lines.put(line)
        lines.put(None)
    threading.Thread(target=read, daemon=True).start()
    return lines


def _wait_for_line(lines: queue.Queue, starts: str, seen: list[str], timeout: float) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=max(0.0, deadline - time.monotonic()))
        except queue.Empty:
            break
        if line is None:
            pytest.fail("ciddp ended early:\n" + "".join(seen))
        seen.append(line)
        if line.startswith(starts):
            return line
    pytest.fail(f"no line {starts!r} from ciddp within {timeout} s:\n" + "".join(seen))


def _drawn(png: Path) -> tuple[int, int]:
    """(the leg: dark pixels in LEG_REGION's darkest column, the plan: red pixels along that column)."""
    region = np.asarray(Image.open(png).convert("RGB")).astype(np.int64)[LEG_REGION]
    dark = (region.max(axis=-1) < 70).sum(axis=0)
    column = int(np.argmax(dark))
    red = (region[..., 0] > 150) & (region[..., 1] < 100) & (region[..., 2] < 90)
    return int(dark[column]), int(red[:, max(0, column - PLAN_BAND):column + PLAN_BAND + 1].sum())


def _is_drawn(dark: int, red: int) -> bool:
    return dark >= MIN_LEG_ROWS and red >= MIN_PLAN_PIXELS


def _served(command: list[str]) -> subprocess.Popen:
    """Start a process that serves (ciddp --serve, rerun --serve-web), stderr piped.

    SIGINT as in a terminal: a test runner started in the background hands it down ignored, and
    Ctrl-C is how the serving ends. BROWSER=true: rerun would open the user's browser."""
    return subprocess.Popen(command, cwd=REPO_ROOT, env={**os.environ, "BROWSER": "true"},
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _ctrl_c(process: subprocess.Popen) -> None:
    process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=30)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def _assert_drawn(link: str, shot: Path) -> None:
    """Open `link` in Chromium; fail on any console warning about the data, or on a missing leg or
    planned foot path. The last screenshot is kept at `shot`, the console beside it."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright not installed (pip install playwright)")
    console = []
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport=VIEWPORT)
            page.on("console", lambda message: console.append((message.type, message.text)))
            page.on("pageerror", lambda error: console.append(("pageerror", str(error))))
            page.goto(link)
            deadline = time.monotonic() + LOAD_TIMEOUT_S
            while True:  # until the leg and plan are drawn (or time is up): loading takes seconds
                page.screenshot(path=shot)
                dark, red = _drawn(shot)
                if _is_drawn(dark, red) or time.monotonic() > deadline:
                    break
                page.wait_for_timeout(1000)
            page.wait_for_timeout(2000)  # frames after the first drawn one: their warnings too
            page.screenshot(path=shot)
            dark, red = _drawn(shot)
        finally:
            browser.close()
            # Every console line beside the screenshot, for a failure's diagnosis.
            shot.with_suffix(".console.txt").write_text("".join(f"{kind}: {text}\n" for kind, text in console
                                                                if kind != "debug"))
    problems = [f"{kind}: {text.strip()[:400]}" for kind, text in console
                if kind in ("warning", "error", "pageerror") and not any(known in text for known in ENVIRONMENT)]
    assert not problems, f"the viewer warned (screenshot {shot}):\n" + "\n".join(problems)
    assert dark >= MIN_LEG_ROWS, f"no leg drawn ({dark} dark pixels in a column where it stands; screenshot {shot})"
    assert red >= MIN_PLAN_PIXELS, f"no planned foot path drawn ({red} red pixels along the leg; screenshot {shot})"


def _link(port: int, web_port: int) -> str:
    return f"http://127.0.0.1:{web_port}/?url={quote(url(port), safe='')}"


def test_the_web_viewer_draws_the_served_run(tmp_path):
    """`ciddp run --serve` as a user runs it; the link it prints, opened once the run is served."""
    port, web_port = free_port(), free_port()   # never rerun's 9876 and 9090: other runs may hold them
    ciddp = _served([sys.executable, "-m", "ciddp.controller.cli", *RUN, "--serve", "--url", url(port),
                     "--web-port", str(web_port), "--out", str(tmp_path / "run.rrd")])
    seen: list[str] = []
    try:
        lines = _lines(ciddp.stderr)
        link = _wait_for_line(lines, "watch the run in a browser: ", seen, 120).split(": ", 1)[1].strip()
        assert link == _link(port, web_port)
        _wait_for_line(lines, "serving the run at ", seen, 300)   # the whole run is on the server
        _assert_drawn(link, tmp_path / "viewer.png")
    finally:
        _ctrl_c(ciddp)
    assert ciddp.returncode == 0, "".join(seen)


def test_the_web_viewer_draws_a_finished_log(tmp_path):
    """The .rrd file of a run, opened later: rerun's own web viewer serving the file (the same
    columns as the live stream; the file, not the stream, is what a user keeps)."""
    if not RERUN.exists():
        pytest.skip("the rerun executable is not installed")
    log = tmp_path / "run.rrd"
    result = subprocess.run([sys.executable, "-m", "ciddp.controller.cli", *RUN, "--out", str(log)], cwd=REPO_ROOT,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    port, web_port = free_port(), free_port()
    rerun = _served([str(RERUN), "--serve-web", "--bind", "127.0.0.1", "--port", str(port),
                     "--web-viewer-port", str(web_port), str(log)])
    try:
        wait_for_port(web_port, rerun)
        wait_for_port(port, rerun)
        _assert_drawn(_link(port, web_port), tmp_path / "viewer.png")
    finally:
        _ctrl_c(rerun)
