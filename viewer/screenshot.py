"""Screenshots of the viewer page in headless Chromium (playwright), for the README and the
browser test, by one code path.

    python -m viewer.screenshot DIR [DIR ...] --out docs/viewer.png [--time 2.5]

Needs Debian's Chromium (``apt-get install chromium``; or give its path with ``--chromium``
or ``CDM_ARM_CHROMIUM``) and the ``playwright`` Python package; no browser download.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import shutil
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from viewer.data import ViewerError

__all__ = ["CHROMIUM_ARGS", "cap_frames_script", "find_chromium", "browser_page",
           "open_viewer_page", "canvas_png", "png_pixels", "canvas_variance",
           "colourful_pixels", "viewer_session", "save_screenshot", "take_screenshot", "main"]

#: Flags for headless Chromium with software WebGL (no GPU) and no background traffic.
CHROMIUM_ARGS = ["--headless=new", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--no-sandbox", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]

#: An init script for `cdm-arm tune` pages (tests/test_tune.py, benchmarks/tune_latency.py).
#: In the page: the time of the last input event, and for each "run k shown:" the milliseconds
#: from it to the moment that text entered the page (a MutationObserver, so the measurement
#: costs the page nothing while it waits).
MARK_INPUT = """
window.__tuneInput = NaN; window.__tuneShown = {};
document.addEventListener('input', () => { window.__tuneInput = performance.now(); }, true);
new MutationObserver((records) => {
  const now = performance.now();
  for (const r of records) {
    const node = r.target.nodeType === 3 ? r.target.parentNode : r.target;
    const m = node && node.textContent ? node.textContent.match(/run (\\d+) shown:/) : null;
    if (m && !(m[1] in window.__tuneShown)) window.__tuneShown[m[1]] = now - window.__tuneInput;
  }
}).observe(document, {subtree: true, childList: true, characterData: true});
"""

#: Hides viser's "Software WebGL rendering detected" toast, which covers the scene.
_HIDE_TOASTS = ".mantine-Notifications-root { display: none !important; }"

#: Marks the three.js canvas (the largest one; uPlot draws on canvases too).
_MARK_3D_CANVAS = """() => {
  const cs = Array.from(document.querySelectorAll('canvas'));
  let best = null, area = 0;
  for (const c of cs) {
    const r = c.getBoundingClientRect();
    const a = r.width * r.height + (c.dataset.engine ? 1e9 : 0);
    if (a > area) { area = a; best = c; }
  }
  if (best) best.setAttribute('data-viewer-3d', '1');
  return best !== null;
}"""

CANVAS_SELECTOR = "canvas[data-viewer-3d]"

#: requestAnimationFrame at most every %f ms (see :func:`browser_page`).
_CAP_FRAMES = """(() => {
  const raf = window.requestAnimationFrame.bind(window);
  let last = 0;
  window.requestAnimationFrame = (cb) => raf((now) => {
    if (now - last >= %f) { last = now; cb(now); } else { window.requestAnimationFrame(cb); }
  });
})();"""


def cap_frames_script(max_fps: float) -> str:
    """An init script (``page.add_init_script``) that caps a page's animation frames at
    ``max_fps`` (see :func:`browser_page`)."""
    return _CAP_FRAMES % (1000.0 / max_fps)


def find_chromium(explicit: str | None = None) -> str | None:
    """Path of a Chromium executable: ``explicit``, ``$CDM_ARM_CHROMIUM``, Debian's
    ``/usr/bin/chromium``, or one on PATH; ``None`` if there is none."""
    for cand in (explicit, os.environ.get("CDM_ARM_CHROMIUM"), "/usr/bin/chromium",
                 shutil.which("chromium"), shutil.which("chromium-browser")):
        if cand and Path(cand).is_file() and os.access(cand, os.X_OK):
            return str(cand)
    return None


@contextlib.contextmanager
def browser_page(width: int = 1600, height: int = 1000, chromium: str | None = None,
                 max_fps: float | None = None) -> Iterator[Any]:
    """A playwright page in headless Chromium (closed on exit).

    ``max_fps``: cap the page's animation frames (requestAnimationFrame, which drives the 3D
    scene's redraws) at this rate: software WebGL redrawing at 60 frames per second takes a
    whole core (tests on a shared machine use 10); ``None``: the browser's own rate."""
    exe = find_chromium(chromium)
    if exe is None:
        raise ViewerError("no Chromium found: install Debian's (apt-get install chromium) or "
                          "set CDM_ARM_CHROMIUM to its path")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:
        raise ViewerError(f"screenshots need the playwright Python package: {exc}") from exc
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            if max_fps is not None:
                page.add_init_script(cap_frames_script(max_fps))
            yield page
        finally:
            browser.close()


def png_pixels(png: bytes) -> np.ndarray:
    """Decode a PNG to an (H, W, C) uint8 array (Pillow)."""
    from PIL import Image

    with Image.open(io.BytesIO(png)) as im:
        return np.asarray(im.convert("RGB"))


def canvas_png(page: Any) -> bytes:
    """PNG of the 3D canvas."""
    return page.locator(CANVAS_SELECTOR).screenshot()


def canvas_variance(png: bytes) -> float:
    """Pixel variance of an image (0 for a blank one)."""
    return float(png_pixels(png).astype(float).var())


def colourful_pixels(rgb: np.ndarray) -> int:
    """Pixels with a clear hue (arm, usage spheres, paths), not white or grey (background,
    grid)."""
    spread = rgb.max(axis=2).astype(int) - rgb.min(axis=2).astype(int)
    return int((spread > 60).sum())


def open_viewer_page(page: Any, url: str, timeout_s: float = 40.0, settle_s: float = 3.0,
                     min_variance: float = 20.0, min_colourful: int = 200) -> None:
    """Load the viewer page and wait until the GUI is there and the 3D scene has rendered
    (the canvas is not blank and shows coloured pixels: the arm, its usage spheres), then
    ``settle_s`` more seconds."""
    page.goto(url, wait_until="domcontentloaded", timeout=timeout_s * 1000)
    page.add_style_tag(content=_HIDE_TOASTS)
    page.wait_for_selector("canvas", timeout=timeout_s * 1000)
    page.get_by_role("button", name="Play").or_(
        page.get_by_role("button", name="Pause")).first.wait_for(timeout=timeout_s * 1000)
    page.locator(".u-title").first.wait_for(timeout=timeout_s * 1000)
    deadline = time.monotonic() + timeout_s
    while True:
        page.evaluate(_MARK_3D_CANVAS)
        with contextlib.suppress(Exception):
            rgb = png_pixels(canvas_png(page))
            if rgb.astype(float).var() > min_variance and colourful_pixels(rgb) > min_colourful:
                break
        if time.monotonic() > deadline:
            raise ViewerError(f"{url}: the 3D scene did not render within {timeout_s:.0f} s")
        time.sleep(0.5)
    time.sleep(settle_s)


@contextlib.contextmanager
def viewer_session(dirs: Sequence[str | Path], *, at_time: float | None = None,
                   width: int = 1600, height: int = 1000, host: str = "127.0.0.1",
                   port: int = 0, chromium: str | None = None, settle_s: float = 3.0,
                   max_fps: float | None = None) -> Iterator[tuple[Any, Any]]:
    """Serve ``dirs`` (as :func:`viewer.app.start_viewer`) and open the page in headless
    Chromium, rendered; yields ``(app, page)``, stops both on exit.

    Args:
        at_time: Clock time [s] shown (default: 40 % into the runs, where the arm moves).
        port: 0 picks a free port.
        max_fps: Cap on the page's animation frames (see :func:`browser_page`).
    """
    from viewer.app import start_viewer

    app = start_viewer(dirs, host=host, port=port)
    try:
        app.set_time(app.t0 + 0.4 * app.duration if at_time is None else at_time)
        with browser_page(width, height, chromium, max_fps=max_fps) as page:
            open_viewer_page(page, app.url, settle_s=settle_s)
            yield app, page
    finally:
        app.stop()


def save_screenshot(page: Any, out_png: str | Path) -> Path:
    """Screenshot of the whole page to ``out_png`` (folders created)."""
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(out))
    return out


def take_screenshot(dirs: Sequence[str | Path], out_png: str | Path, *, at_time: float | None
                    = None, width: int = 1600, height: int = 1000, host: str = "127.0.0.1",
                    port: int = 0, chromium: str | None = None, settle_s: float = 3.0) -> Path:
    """Serve ``dirs``, open the page in headless Chromium and save a screenshot of it to
    ``out_png`` (:func:`viewer_session` then :func:`save_screenshot`)."""
    with viewer_session(dirs, at_time=at_time, width=width, height=height, host=host,
                        port=port, chromium=chromium, settle_s=settle_s) as (_, page):
        return save_screenshot(page, out_png)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m viewer.screenshot", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dirs", nargs="+", help="run folders or compare folders")
    parser.add_argument("--out", required=True, help="PNG to write")
    parser.add_argument("--time", type=float, default=None, help="clock time shown [s]")
    parser.add_argument("--width", type=int, default=1600)
    parser.add_argument("--height", type=int, default=1000)
    parser.add_argument("--chromium", default=None, help="Chromium executable")
    args = parser.parse_args(argv)
    try:
        out = take_screenshot(args.dirs, args.out, at_time=args.time, width=args.width,
                              height=args.height, chromium=args.chromium)
    except ViewerError as exc:
        print(f"viewer.screenshot: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
