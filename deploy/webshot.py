"""Screenshot the Rerun web viewer (``flexmlfd view --serve``) in headless Chromium.

A documentation tool (docs/viewer.md, "The web viewer, headless"), not part of a run.
It needs Debian's Chromium (``apt-get install chromium``) and ``pip install playwright
pillow`` in any environment; the browser is /usr/bin/chromium, so ``playwright install``
is never run::

    python deploy/webshot.py --out viewer-web.png \
        --url 'http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy'

Chromium's own ``--screenshot`` cannot be used: it shoots right after the page's
``load`` event (and ``--virtual-time-budget`` runs out at once), which is before the
wasm viewer has been compiled and has drawn a frame, so the picture is the blank page or
"Loading Application Bundle...". This script polls screenshots until the page is
visibly drawn (many colours, enough non-background pixels), lets the viewer settle for
``--settle`` seconds, then takes the final shot.
"""

import argparse
import io
import sys
import tempfile
import time

from PIL import Image
from playwright.sync_api import sync_playwright

# Needed on a closed network: without them Chromium's background services keep
# trying to reach Google and connections are refused.
BASE_FLAGS = [
    "--no-sandbox",  # running as root
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-quic",
]
# WebGL2 through ANGLE on SwiftShader (CPU Vulkan inside Chromium); no GPU, no display.
GL_FLAGS = [
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--enable-webgl",
    "--ignore-gpu-blocklist",
]
# Optional: also expose a WebGPU adapter (SwiftShader Vulkan). wgpu then prefers WebGPU.
WEBGPU_FLAGS = ["--enable-unsafe-webgpu", "--enable-features=Vulkan", "--use-vulkan=swiftshader"]


def drawn(png: bytes, min_colours: int, min_share: float) -> tuple[bool, int, float]:
    """Whether a screenshot shows a drawn viewer rather than the blank/loading page."""
    img = Image.open(io.BytesIO(png)).convert("RGB").reduce(2)
    colours = len(img.getcolors(1 << 20) or [])
    bg = img.getpixel((img.width // 2, img.height - 2))  # page background, bottom centre
    px = img.get_flattened_data() if hasattr(img, "get_flattened_data") else img.getdata()
    far = sum(1 for p in px if sum(abs(a - b) for a, b in zip(p, bg, strict=True)) > 60)
    share = far / (img.width * img.height)
    return colours >= min_colours and share >= min_share, colours, share


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--url", required=True, help="web viewer URL as printed in view.log")
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    ap.add_argument("--size", default="1600x1000", help="viewport WIDTHxHEIGHT")
    ap.add_argument(
        "--gpu",
        choices=["webgl", "webgpu", "none"],
        default="webgl",
        help="GL flags: webgl (SwiftShader WebGL2), webgpu (also WebGPU), none",
    )
    ap.add_argument("--deadline", type=float, default=180, help="give up after this many seconds")
    ap.add_argument(
        "--settle",
        type=float,
        default=15,
        help="seconds to let the viewer catch up after it first drew",
    )
    ap.add_argument("--min-colours", type=int, default=800)
    ap.add_argument("--min-share", type=float, default=0.03)
    ap.add_argument(
        "--colours", type=int, default=256, help="quantise the PNG (0: keep truecolour)"
    )
    ap.add_argument("--console-log", help="write the page's console messages here")
    ap.add_argument("--gpu-info", help="also save chrome://gpu as text here")
    a = ap.parse_args()
    w, h = (int(v) for v in a.size.split("x"))
    flags = BASE_FLAGS + {"webgl": GL_FLAGS, "webgpu": GL_FLAGS + WEBGPU_FLAGS, "none": []}[a.gpu]
    console = []

    def on_console(m):
        console.append(f"{time.monotonic() - t0:7.1f} {m.type}: {m.text}")
        if m.type in ("error", "warning"):
            print("console", m.type, m.text[:200].replace("\n", " "), file=sys.stderr, flush=True)

    with (
        sync_playwright() as p,
        tempfile.TemporaryDirectory(
            prefix="webshot-chromium-", ignore_cleanup_errors=True
        ) as profile,
    ):
        ctx = p.chromium.launch_persistent_context(
            profile,  # a fresh profile every time
            executable_path=a.chromium,
            headless=True,
            args=flags,
            # Playwright adds --enable-unsafe-swiftshader itself. Its ignore_default_args
            # drops the flag from the whole command line, ours included, so only for --gpu none.
            ignore_default_args=["--enable-unsafe-swiftshader"] if a.gpu == "none" else None,
            viewport={"width": w, "height": h},
            device_scale_factor=1,
        )
        try:
            if a.gpu_info:
                g = ctx.new_page()
                g.goto("chrome://gpu")
                # chrome://gpu draws into a shadow root, asynchronously; locators pierce it
                # (wait_for_function is refused there: the page's CSP forbids eval).
                g.wait_for_timeout(3000)
                with open(a.gpu_info, "w") as f:
                    f.write(g.locator("info-view #content").inner_text(timeout=15000))
                g.close()
            pg = ctx.pages[0] if ctx.pages else ctx.new_page()
            t0 = time.monotonic()
            pg.on("console", on_console)
            pg.on(
                "pageerror",
                lambda e: console.append(f"{time.monotonic() - t0:7.1f} pageerror: {e}"),
            )
            # "commit": don't wait for `load`; the page links Google Fonts, unreachable here.
            pg.goto(a.url, wait_until="commit")
            first = None
            while True:
                el = time.monotonic() - t0
                if el > a.deadline:
                    pg.screenshot(path=a.out)
                    print(
                        f"not drawn after {a.deadline:.0f} s; last screenshot in {a.out}",
                        file=sys.stderr,
                    )
                    return 1
                ok, colours, share = drawn(pg.screenshot(), a.min_colours, a.min_share)
                print(
                    f"{el:6.1f} s: {colours} colours, {share:.1%} drawn",
                    file=sys.stderr,
                    flush=True,
                )
                if ok and first is None:
                    first = time.monotonic()
                    print(
                        f"viewer drew after {el:.1f} s; settling {a.settle:.0f} s", file=sys.stderr
                    )
                if first is not None:
                    # No more screenshots while settling: each one stalls the software
                    # renderer (ReadPixels) and slows the viewer's catching up.
                    time.sleep(max(0.0, a.settle - (time.monotonic() - first)))
                    break
                time.sleep(1)
            png = pg.screenshot()
            backend = next(
                (
                    c.split("wgpu adapter backend:", 1)[1].strip()[:120]
                    for c in console
                    if "wgpu adapter backend:" in c
                ),
                "not reported",
            )
            print(f"viewer's wgpu adapter: {backend}", file=sys.stderr)
        finally:
            if a.console_log:
                with open(a.console_log, "w") as f:
                    f.write("\n".join(console) + "\n")
            ctx.close()
    img = Image.open(io.BytesIO(png)).convert("RGB")
    if a.colours:
        img = img.quantize(a.colours, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    img.save(a.out, optimize=True)
    print(f"wrote {a.out} ({img.width}x{img.height})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
