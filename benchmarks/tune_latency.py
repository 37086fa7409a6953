"""Change-to-plot latency of ``cdm-arm tune`` in headless Chromium, and what a warm worker buys.

    .venv/bin/python benchmarks/tune_latency.py [--changes 8] [--screenshot docs/tune.png]

For the paper case (AST-MFTSM) and the UR5 case (benchmarks/tune_ur5_failing.toml): a tune
server, a headless Chromium tab, ``--changes`` gain changes typed into the page; for each,
the seconds from the input event to the page showing the new run (measured in the page by
a MutationObserver), the page's own figure (change received to plots sent) and the worker's
time. Then
the same run in a process started for it (spawn, import, scenario, run), the design the warm
pool replaces. Needs Debian's Chromium.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

CASES = (  # scenario, controller, field, values typed in turn
    ("paper_2dof.toml", "astmftsm", "k3", (6.0, 7.0, 5.0, 6.5)),
    ("tune_ur5_failing.toml", "astmftsm", "M_bar · wrist_3_joint",
     (0.0012, 0.0010, 0.0014, 0.0011)),
)




def _cold(path: str, controller: str, queue: mp.Queue) -> None:
    t0 = time.perf_counter()
    import warnings

    warnings.simplefilter("ignore")
    from cdm_arm.experiment.scenario import load_scenario, run_scenario

    scenario = load_scenario(path)
    scenario.validate()
    run_scenario(scenario, controller, progress=False)
    queue.put(time.perf_counter() - t0)


def cold_run(path: Path, controller: str) -> float:
    """Seconds from starting a process to its finished run (spawn, imports, run)."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    t0 = time.perf_counter()
    proc = ctx.Process(target=_cold, args=(str(path), controller, queue))
    proc.start()
    queue.get(timeout=600)
    proc.join()
    return time.perf_counter() - t0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--changes", type=int, default=8)
    parser.add_argument("--screenshot", metavar="PNG",
                        help="save the UR5 page after its last change (docs/tune.png)")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    from viewer.screenshot import _HIDE_TOASTS, CHROMIUM_ARGS, MARK_INPUT, find_chromium
    from viewer.tune import start_tune

    exe = find_chromium()
    if exe is None:
        print("needs Debian's chromium", file=sys.stderr)
        return 2
    load = os.getloadavg()[0]
    print(f"# tune_latency  {time.strftime('%Y-%m-%d %H:%M')}  {os.cpu_count()} cores  "
          f"load {load:.2f}")
    print("case          changes  browser median / max [s]  page median [s]  "
          "worker median [s]  cold process [s]")
    for name, controller, label, values in CASES:
        path = ROOT / "benchmarks" / name
        with start_tune(path, [controller], port=0) as tune, sync_playwright() as p:
            browser = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
            tab = browser.new_page(viewport={"width": 1280, "height": 800})
            tab.add_init_script(MARK_INPUT)
            tab.goto(tune.url, timeout=120_000)
            tab.get_by_text("change a field").first.wait_for(timeout=120_000)
            while not tune.pages:
                time.sleep(0.05)
            page = next(iter(tune.pages.values()))
            field = tab.get_by_label(label, exact=True).first
            wall, shown, worker = [], [], []
            for k in range(args.changes + 1):
                # From an idle page, as a user changes a value after looking at the last
                # run (and as tests/test_tune.py measures): no run or analysis left, a frame
                # of the 3D scene drawn.
                while tune.pool.busy() or tune.analysis.busy() or page.view.scene_pending:
                    time.sleep(0.02)
                tab.evaluate("() => new Promise(r => requestAnimationFrame(() => "
                             "requestAnimationFrame(() => r(true))))")
                field.fill(str(values[k % len(values)]))
                ms = tab.wait_for_function(f"window.__tuneShown['{k + 1}']", polling=50,
                                           timeout=120_000).json_value()
                if k == 0:
                    continue  # the first change of a page warms the browser's path
                wall.append(float(ms) / 1000.0)
                shown.append(page.latency)
                worker.append(page.worker_s)
                print(f"  change {k}: browser {wall[-1]:.3f} s, page {page.latency:.3f} s "
                      f"(reply after {page.reply_s:.3f} s, worker {page.worker_s:.3f} s, "
                      f"{page.worker_cpu_s:.3f} s CPU, "
                      f"drawing {page.draw_s:.3f} s)", flush=True)
            if args.screenshot and "ur5" in name:
                tab.add_style_tag(content=_HIDE_TOASTS)
                time.sleep(2.0)  # the 3D scene's last frame
                tab.screenshot(path=args.screenshot)
            browser.close()
        cold = cold_run(path, controller)
        print(f"{name:<22} {args.changes:>3}  {statistics.median(wall):>10.3f} / "
              f"{max(wall):.3f}  {statistics.median(shown):>15.3f}  "
              f"{statistics.median(worker):>17.3f}  {cold:>16.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
