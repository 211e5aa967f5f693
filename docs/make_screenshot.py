"""Regenerate docs/viewer.png: the Rerun web viewer on a demo recording, in headless Chromium.

Not part of the package or the tests. Needs Debian's ``chromium`` and
Playwright in a separate environment (it drives the system browser; no
browser download):

    apt-get install chromium
    python3 -m venv /tmp/pw && /tmp/pw/bin/pip install playwright
    uv run coachd demo --rollouts 15 --out runs/shot
    /tmp/pw/bin/python docs/make_screenshot.py runs/shot/recording.rrd docs/viewer.png

The native viewer under Xvfb rendered black here (Vulkan on llvmpipe without
DRI3) and refused the GL backend (no R32Float render target); the web
viewer on SwiftShader works.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from playwright.sync_api import sync_playwright

RERUN = Path(__file__).resolve().parents[1] / ".venv" / "bin" / "rerun"


def main(rrd: str, out: str, wait: float = 45.0) -> None:
    server = subprocess.Popen(
        [str(RERUN), "--web-viewer", "--serve-web", "--bind", "127.0.0.1"]
        + ["--web-viewer-port", "9090", "--port", "9877", rrd],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # the wrapper starts the real viewer: stop the whole group
    )
    try:
        time.sleep(5)
        url = "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9877%2Fproxy"
        with sync_playwright() as p:
            browser = p.chromium.launch(
                executable_path="/usr/bin/chromium",
                args=["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"],
            )
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            page.goto(url)
            time.sleep(wait)  # the wasm viewer compiles and loads the recording
            page.screenshot(path=out)
            browser.close()
    finally:
        os.killpg(server.pid, signal.SIGTERM)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
