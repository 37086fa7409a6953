"""CPU cost of one 1 ms control period: the closed loop on the fused engine (AST-MFTSM on the
paper case, UR5 and Panda scenarios; the whole `simulate_fast` call, best of 2) with the
sub-steps it took, and `FlexiblePlant.step` called from a Python loop on the 2-DOF arm
(20 000 steps holding torque + 0.01 N·m, best of 5).

    .venv/bin/python benchmarks/period_cost.py

CPU time of this process (`time.process_time`): less disturbed by other processes than wall
time, still noisy on a loaded machine; compare rows of one run, or runs interleaved.
"""

from __future__ import annotations

import os
import time
import warnings
from pathlib import Path

import numpy as np

from cdm_arm import FlexiblePlant, load_arm
from cdm_arm.engine import simulate_fast
from cdm_arm.experiment.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
CASES = ("paper_2dof", "ur5_envelope", "panda_envelope")


def closed_loop(name: str, controller: str = "astmftsm") -> tuple[float, dict]:
    """(CPU µs per period, the integrator's counts) of the scenario's closed loop."""
    sc = load_scenario(ROOT / "benchmarks" / f"{name}.toml")
    inp = {**sc.simulation_inputs(controller), "progress": False}
    simulate_fast(**{**inp, "duration": 0.01})
    best, res = np.inf, None
    for _ in range(2):
        c0 = time.process_time()
        res = simulate_fast(**inp)
        best = min(best, time.process_time() - c0)
    return best / (len(res.t) - 1) * 1e6, res.meta["integrator"]


def plant_step(steps: int = 20_000) -> float:
    """CPU µs per FlexiblePlant.step on the 2-DOF arm from a Python loop."""
    arm = load_arm(ROOT / "urdf" / "cable_arm_2dof.urdf")
    plant = FlexiblePlant(arm)
    q0 = np.array([0.3, -0.2])
    tau = plant.holding_torque(q0) + 0.01
    s0 = plant.equilibrium_state(q0)
    plant.step(s0, tau, 1e-3)
    best = np.inf
    for _ in range(5):
        s = s0
        c0 = time.process_time()
        for _ in range(steps):
            s = plant.step(s, tau, 1e-3)
        best = min(best, time.process_time() - c0)
    return best / steps * 1e6


def main() -> int:
    warnings.simplefilter("ignore")
    print(f"# period_cost, load {os.getloadavg()[0]:.1f}")
    for name in CASES:
        us, integ = closed_loop(name)
        print(f"{name:<16} {us:6.2f} CPU µs/period  sub-steps {integ['substeps_total']}, "
              f"most {integ['substeps_max_per_period']}, rejected {integ['rejected']}",
              flush=True)
    print(f"FlexiblePlant.step, 2-DOF, Python loop: {plant_step():.2f} CPU µs")
    print(f"# load at the end {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
