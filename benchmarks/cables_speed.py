"""Real-time factor of routed cable arms (issue 26): the Python cable loop
(``simulate_cables``, NumPy/SciPy RODAS4) against the compiled one
(``simulate_cables_fast``), on the paper's 2-DOF case rebuilt as its 2n and n+1 arms, at the
scenario's disturbance (no slack) and at 20 N·m cos 5t (slack and kinks), with the largest
difference between the two runs' q and their sub-step counts.
Prints a markdown table. Run: `.venv/bin/python benchmarks/cables_speed.py
[--duration S] [--controllers a,b]` (default the scenario's 20 s, astmftsm and tdc).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from cdm_arm.experiment.cables import run_cable_scenario
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.signals.disturbance import CosineDisturbance

ROOT = Path(__file__).resolve().parent.parent
URDF = ROOT / "urdf"
ARMS = (("2n", URDF / "cable_arm_2dof_2n.cables.toml"),
        ("n+1", URDF / "cable_arm_2dof_n1.cables.toml"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=None, help="simulated time [s]")
    ap.add_argument("--controllers", default="astmftsm,tdc", help="comma-separated labels")
    args = ap.parse_args()
    sc = load_scenario(ROOT / "benchmarks" / "paper_2dof.toml")
    duration = sc.duration if args.duration is None else args.duration
    # compile (or load from numba's cache) before anything is timed
    run_cable_scenario(sc, "tdc", ARMS[0][1], 0.01, None, engine="fast")
    print("| arm | disturbance | controller | simulated [s] | Python loop x real time | "
          "compiled x real time | speed-up | compiled, whole call [s] | max abs Δq [rad] | "
          "sub-steps (rejected) | slack samples |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for label, routing in ARMS:
        for dist_label, dist in (("scenario", None),
                                 ("20 cos 5t", CosineDisturbance(20.0, 5.0, 2))):
            for ctrl in args.controllers.split(","):
                runs, calls = {}, {}
                for engine in ("reference", "fast"):
                    t0 = time.perf_counter()
                    runs[engine] = run_cable_scenario(sc, ctrl, routing, duration, dist,
                                                      engine=engine)
                    calls[engine] = time.perf_counter() - t0
                slow, fast = runs["reference"], runs["fast"]
                sim = float(slow.t[-1])  # the run may stop early (envelope left)
                rtf = {e: sim / r.wall_time_s for e, r in runs.items()}
                dq = float(np.max(np.abs(slow.q - fast.q))) if len(slow.t) == len(
                    fast.t) else float("nan")
                info = [r.meta["integrator"] for r in (slow, fast)]
                subs = " / ".join(f"{i['substeps_total']} ({i['rejected']})" for i in info)
                print(f"| {label} | {dist_label} | {ctrl} | {sim:.3g} | "
                      f"{rtf['reference']:.2f} | {rtf['fast']:.1f} | "
                      f"{rtf['fast'] / rtf['reference']:.0f}x | {calls['fast']:.2f} | "
                      f"{dq:.2g} | {subs} | {int(fast.cables.slack.any(axis=1).sum())} |",
                      flush=True)


if __name__ == "__main__":
    main()
