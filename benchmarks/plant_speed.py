"""Plant speed: µs per `FlexiblePlant.step` called from Python on the 2-DOF cable arm, UR5 and
Panda, for the default integrator (error-controlled ROS34PW2 reusing its link derivatives) and
the first version's RODAS4 (error-controlled, exact Jacobian), on the compiled plant
(the default backend: the fused engine's kernels) and on the NumPy reference.

Prints a table. Run: `.venv/bin/python benchmarks/plant_speed.py`. Timings on a shared
machine are noisy; compare the rows of one run rather than numbers across runs.
"""

from __future__ import annotations

import os
import platform
import time
import warnings
from pathlib import Path

import numpy as np

from cdm_arm import DefaultTransmissionWarning, FlexiblePlant, load_arm

ROOT = Path(__file__).resolve().parent.parent
ARMS = {"cable_arm_2dof": ROOT / "urdf" / "cable_arm_2dof.urdf", "ur5": "ur5", "panda": "panda"}


def time_steps(plant: FlexiblePlant, steps: int = 2000) -> tuple[float, float]:
    """Median over 5 repeats of the mean µs per step, holding torque plus a small offset: wall
    and CPU time (this process; what a dedicated core would give on a loaded machine)."""
    arm = plant.arm
    q0 = 0.5 * (np.maximum(arm.lower_limits, -1.0) + np.minimum(arm.upper_limits, 1.0))
    tau = plant.holding_torque(q0) + 0.01
    plant.step(plant.equilibrium_state(q0), tau, 1e-3)  # compile / load the kernels
    samples, cpu = [], []
    for _ in range(5):
        s = plant.equilibrium_state(q0)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            s = plant.step(s, tau, 1e-3)
        samples.append((time.perf_counter() - t0) / steps * 1e6)
        cpu.append((time.process_time() - c0) / steps * 1e6)
    return float(np.median(samples)), float(np.median(cpu))


def main() -> None:
    print(
        f"# plant_speed  {time.strftime('%Y-%m-%d %H:%M')}  "
        f"{platform.processor() or platform.machine()}  python {platform.python_version()}  "
        f"load {os.getloadavg()[0]:.2f}"
    )
    print(f"{'arm':16s} {'joints':>6s} {'method':>7s} {'backend':>9s} {'µs/step':>9s} "
          f"{'CPU µs':>9s} {'steps/s':>9s}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultTransmissionWarning)
        for name, src in ARMS.items():
            arm = load_arm(src)
            for method in ("ros34pw2", "rodas4"):
                for backend in ("compiled", "numpy"):
                    us, cpu = time_steps(FlexiblePlant(arm, method=method, backend=backend),
                                         steps=2000 if backend == "compiled" else 300)
                    print(f"{name:16s} {arm.n_joints:6d} {method:>7s} {backend:>9s} {us:9.1f} "
                          f"{cpu:9.1f} {1e6 / us:9.0f}")


if __name__ == "__main__":
    main()
