"""Integrator accuracy: max |q − q_ref| of `FlexiblePlant` against SciPy DOP853 (rtol 1e-12).

The problem of tests/test_plant.py: 5 s open loop from rest hanging down, smooth sinusoidal
torques about the holding torque, ZOH at 1 ms. Also runs classical RK4 with sub-steps as the
explicit reference point. Run: `.venv/bin/python benchmarks/integrator_accuracy.py`.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np

from cdm_arm import DefaultTransmissionWarning, FlexiblePlant, load_arm
from cdm_arm.plant_reference import integrate_reference, sub_stepped_rk4

ROOT = Path(__file__).resolve().parent.parent
DT, DURATION = 1e-3, 5.0


def problem(arm):
    if arm.n_joints == 2:
        q0, amp = np.array([-np.pi / 2, 0.0]), np.array([1.0, 0.2])
    else:
        q0 = np.array([0.0, -1.2, 1.0, -1.0, 0.5, 0.3, 0.2][: arm.n_joints])
        amp = 0.3 * np.diag(arm.mass_matrix(q0))
    t = np.arange(round(DURATION / DT)) * DT
    return q0, arm.gravity(q0) + amp * np.sin(2 * np.pi * 0.4 * t)[:, None]


def main() -> None:
    print(f"# integrator_accuracy {time.strftime('%Y-%m-%d')}: {DURATION} s open loop, dt = {DT} s")
    print(f"{'arm':16s} {'method':18s} {'max|q-q_ref| [rad]':>20s} {'µs/step':>9s}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultTransmissionWarning)
        for name, src in (
            ("cable_arm_2dof", ROOT / "urdf" / "cable_arm_2dof.urdf"),
            ("ur5", "ur5"),
        ):
            arm = load_arm(src)
            n = arm.n_joints
            q0, taus = problem(arm)
            x0 = FlexiblePlant(arm).equilibrium_state(q0).x
            ref = integrate_reference(arm.model, arm.transmission, x0, taus, DT)
            for method, sub in (("rodas4", 1), ("rodas4", 2), ("ros4", 1), ("ros4", 2)):
                plant = FlexiblePlant(arm, method=method, substeps=sub)
                s = plant.equilibrium_state(q0)
                xs = [s.x]
                t0 = time.perf_counter()
                for tau in taus:
                    s = plant.step(s, tau, DT)
                    xs.append(s.x)
                us = (time.perf_counter() - t0) / len(taus) * 1e6
                err = np.abs(np.array(xs)[:, :n] - ref[:, :n]).max()
                print(f"{name:16s} {method + f' x{sub}':18s} {err:20.2e} {us:9.1f}")
            for sub in (5, 10):
                t0 = time.perf_counter()
                with np.errstate(all="ignore"):
                    xs = sub_stepped_rk4(arm.model, arm.transmission, x0, taus, DT, sub)
                us = (time.perf_counter() - t0) / len(taus) * 1e6
                err = np.abs(xs[:, :n] - ref[:, :n]).max()
                label = f"{err:20.2e}" if np.isfinite(err) and err < 1 else f"{'diverges':>20s}"
                print(f"{name:16s} {f'rk4 x{sub}':18s} {label} {us:9.1f}")


if __name__ == "__main__":
    main()
