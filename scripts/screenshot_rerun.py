"""Screenshot of Rerun's web viewer in headless Chromium (for the docs' pictures).

Usage: ``.venv/bin/python scripts/screenshot_rerun.py URL OUT.png [--wait 60] [--size 1600x1000]``

Starts ``chromium --headless=new`` with a DevTools port, opens ``URL`` (add
``&renderer=webgl``: software GL has no WebGPU), waits ``--wait`` seconds for the viewer to
load and draw, and saves ``Page.captureScreenshot`` to ``OUT.png``.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import socket
import subprocess
import time
import urllib.request

import websockets


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _shoot(ws_url: str, url: str, out: str, wait_s: float) -> None:
    async with websockets.connect(ws_url, max_size=None) as ws:
        n = 0

        async def call(method, **params):
            nonlocal n
            n += 1
            await ws.send(json.dumps({"id": n, "method": method, "params": params}))
            while True:
                msg = json.loads(await ws.recv())
                if msg.get("id") == n:
                    return msg.get("result", {})

        await call("Page.enable")
        await call("Page.navigate", url=url)
        await asyncio.sleep(wait_s)
        shot = await call("Page.captureScreenshot", format="png")
        with open(out, "wb") as f:
            f.write(base64.b64decode(shot["data"]))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("url")
    p.add_argument("out")
    p.add_argument("--wait", type=float, default=60.0)
    p.add_argument("--size", default="1600x1000")
    args = p.parse_args()
    port = _free_port()
    w, h = args.size.split("x")
    chrome = subprocess.Popen(["chromium", "--headless=new", "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
                               "--enable-unsafe-swiftshader", f"--window-size={w},{h}",
                               f"--remote-debugging-port={port}", "about:blank"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        for _ in range(100):
            try:
                pages = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list"))
                break
            except OSError:
                time.sleep(0.2)
        page = next(pg for pg in pages if pg.get("type") == "page")
        asyncio.run(_shoot(page["webSocketDebuggerUrl"], args.url, args.out, args.wait))
        print(f"wrote {args.out}")
    finally:
        chrome.terminate()
        chrome.wait(10)


if __name__ == "__main__":
    main()
