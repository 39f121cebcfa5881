"""The viewer screenshot in docs/img: rerun's web viewer in headless Chromium, captured over the
DevTools protocol once the recording has loaded (a fixed wait; llvmpipe/SwiftShader is slow).

    rerun --serve-web --web-viewer-port 9090 --port 9876 run.rrd &
    .venv/bin/python docs/img/screenshot.py --out docs/img/viewer.png [--wait 60]

Needs the Debian package chromium and the websockets module (a dependency of the viewer stack).
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request


async def _capture(ws_url: str, url: str, wait: float, out: str, width: int, height: int) -> None:
    import websockets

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

        await call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)
        await call("Page.navigate", url=url)
        await asyncio.sleep(wait)
        shot = await call("Page.captureScreenshot", format="png")
        with open(out, "wb") as f:
            f.write(base64.b64decode(shot["data"]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--viewer", default="http://127.0.0.1:9090/")
    ap.add_argument("--grpc", default="rerun+http://127.0.0.1:9876/proxy")
    ap.add_argument("--wait", type=float, default=60.0, help="seconds to let the recording load and draw")
    ap.add_argument("--width", type=int, default=1600)
    ap.add_argument("--height", type=int, default=900)
    args = ap.parse_args(argv)
    url = f"{args.viewer}?url={urllib.parse.quote(args.grpc, safe='')}&renderer=webgl"
    with tempfile.TemporaryDirectory() as profile:
        chrome = subprocess.Popen(["chromium", "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
                                   "--enable-unsafe-swiftshader", f"--window-size={args.width},{args.height}",
                                   "--remote-debugging-port=9222", f"--user-data-dir={profile}", "about:blank"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            for _ in range(100):
                try:
                    pages = json.load(urllib.request.urlopen("http://127.0.0.1:9222/json"))
                    break
                except OSError:
                    time.sleep(0.2)
            page = next(p for p in pages if p.get("type") == "page")
            asyncio.run(_capture(page["webSocketDebuggerUrl"], url, args.wait, args.out, args.width, args.height))
        finally:
            chrome.terminate()
            chrome.wait(timeout=30)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
