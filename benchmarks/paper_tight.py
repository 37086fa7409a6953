"""Paper case (20 s), fused engine: the default integrator (error-controlled ROS34PW2 with its
link derivatives reused) against a tight-tolerance run (error-controlled RODAS4 at rtol = atol
= 1e-8, exact Jacobian) and against the first version's default (one RODAS4 step per period):
max |Δq| and the largest relative difference of each metric, per controller.
Run: `.venv/bin/python benchmarks/paper_tight.py`.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from cdm_arm.engine import simulate_fast, warmup
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.plant.flexible import FlexiblePlant
from cdm_arm.plant.step_control import StepControl

KEYS = ("rms_error", "max_abs_error", "final_abs_error", "convergence_time", "rms_torque",
        "peak_torque", "torque_variation", "envelope_min_margin")


def rel(a: dict, b: dict) -> dict[str, float]:
    """Largest relative difference over the joints, per metric."""
    out = {}
    for k in KEYS:
        x, y = np.array(a[k], float), np.array(b[k], float)
        out[k] = float(np.max(np.abs(x - y) / np.maximum(np.abs(y), 1e-300)))
    return out


def main() -> None:
    warmup()
    sc = load_scenario(Path(__file__).resolve().parent / "paper_2dof.toml")
    print(f"# paper_tight {time.strftime('%Y-%m-%d %H:%M')} load {os.getloadavg()[0]:.2f}")
    for ctrl in ("astmftsm", "nftsm", "tdc"):
        inp = {**sc.simulation_inputs(ctrl), "progress": False}
        arm = inp["arm"]
        plants = {"default": FlexiblePlant(arm), "old x1": FlexiblePlant(arm, "rodas4", 1),
                  "tight": FlexiblePlant(arm, "rodas4", None, StepControl(rtol=1e-8, atol=1e-8))}
        res = {name: simulate_fast(**{**inp, "plant": p}) for name, p in plants.items()}
        d, o, t = res["default"], res["old x1"], res["tight"]
        print(f"{ctrl}: integrator {d.meta['integrator']}; tight run "
              f"{t.meta['integrator']['substeps_total']} sub-steps")
        print(f"   max|q_default - q_old| {np.abs(d.q - o.q).max():.2e}  "
              f"max|q_default - q_tight| {np.abs(d.q - t.q).max():.2e}  "
              f"max|q_old - q_tight| {np.abs(o.q - t.q).max():.2e}")
        for label, a, b in (("default vs tight", d, t), ("old x1 vs tight", o, t),
                            ("default vs old", d, o)):
            diffs = rel(a.metrics(), b.metrics())
            print(f"   {label:17s} " + " ".join(f"{k}={v:.2%}" for k, v in diffs.items()))


if __name__ == "__main__":
    main()
