"""Closed-loop accuracy against a tight run, per tolerance (issue 25, item 2).

A scenario's closed loop (default benchmarks/ur5_envelope.toml with AST-MFTSM, 8 s) on the
fused engine with the default integrator (error-controlled ROS34PW2) at several tolerances
(rtol = atol), against a tight run (RODAS4 at 1e-12) and a second tight run (RODAS4 at 1e-11,
which says how far "tight" itself is defined). Columns: max |q − q_tight| over the joints at
the end of the run, at the end of the move (``--t-move``, the trajectory's t1) and at a few
times between, the sub-steps, and the CPU µs per period.

    .venv/bin/python benchmarks/closed_loop_accuracy.py [--scenario benchmarks/ur5_envelope.toml]
        [--controller astmftsm] [--tols 1e-5,1e-6,1e-8,1e-10]

What it shows on UR5 (docs/speed.md): the difference between two runs grows about tenfold
per 0.5 s once the arm holds its end pose (t > 4 s), whatever its origin, so the distance at
the end measures the closed loop's sensitivity more than the integrator.
"""

from __future__ import annotations

import argparse
import datetime
import os
import time
import warnings
from pathlib import Path

import numpy as np

from cdm_arm.engine import simulate_fast
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.plant.flexible import FlexiblePlant, StepControl

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "benchmarks" / "ur5_envelope.toml"))
    ap.add_argument("--controller", default="astmftsm")
    ap.add_argument("--tols", default="1e-5,1e-6,1e-8,1e-10")
    ap.add_argument("--t-move", type=float, default=None,
                    help="end of the move [s] (default: the trajectory's t1)")
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    sc = load_scenario(a.scenario)
    inp = {**sc.simulation_inputs(a.controller), "progress": False}
    t_move = a.t_move if a.t_move is not None else float(sc.data["trajectory"]["t1"])

    def run(method: str, tol: float):
        plant = FlexiblePlant(inp["arm"], method, substeps=None,
                              control=StepControl(rtol=tol, atol=tol))
        c0 = time.process_time()
        res = simulate_fast(**{**inp, "plant": plant})
        return res, (time.process_time() - c0) / (len(res.t) - 1) * 1e6

    simulate_fast(**{**inp, "duration": 0.01})  # compile / load the kernels
    tight, _ = run("rodas4", 1e-12)
    t = tight.t
    marks = [float(v) for v in np.linspace(0.0, t[-1], 9)[1:]]
    idx = [int(np.argmin(np.abs(t - v))) for v in marks]
    k_move = int(np.argmin(np.abs(t - t_move)))
    print(f"# {Path(a.scenario).name}, {a.controller}, {datetime.datetime.now():%Y-%m-%d %H:%M}"
          f", load {os.getloadavg()[0]:.1f}; reference: RODAS4 rtol = atol = 1e-12")
    print(f"{'run':<18} {'end':>8} {f't={t[k_move]:g}':>8}  max |q - q_tight| at t = "
          + " ".join(f"{v:>7.2f}" for v in marks) + f" {'sub':>7} {'rej':>4} {'us/per':>7}")
    runs = [("rodas4", 1e-11)] + [("ros34pw2", float(v)) for v in a.tols.split(",")]
    for method, tol in runs:
        res, us = run(method, tol)
        d = np.abs(res.q - tight.q).max(axis=1)
        i = res.meta["integrator"]
        print(f"{method + f' {tol:g}':<18} {d[-1]:>8.1e} {d[k_move]:>8.1e}  {'':>24}"
              + " ".join(f"{d[k]:>7.0e}" for k in idx)
              + f" {i['substeps_total']:>7} {i['rejected']:>4} {us:>7.1f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
