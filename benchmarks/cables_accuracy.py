"""Accuracy of the kink-locating plant through slack (issue 26): closed-loop runs (tdc, a
20 N·m cos 5t disturbance that slackens cables) on the 2n rebuild of the paper's arm and on
the 3-joint n+1 arm, their motor torques replayed on the tight reference (DOP853 at 1e-12,
restarted at every kink by a solve_ivp event): max |q − q_ref| [rad], slack samples, kinks.
Run: `.venv/bin/python benchmarks/cables_accuracy.py`.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np

from cdm_arm import load_arm
from cdm_arm.control.distribution import TensionDistribution
from cdm_arm.experiment.cables import run_cable_scenario
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.plant.cables import CablePlant, integrate_cables_reference
from cdm_arm.signals.disturbance import CosineDisturbance

ROOT = Path(__file__).resolve().parent.parent
CASES = (  # (label, scenario, routing file or None, amplitude [N·m], duration [s])
    ("2-DOF 2n", ROOT / "benchmarks" / "paper_2dof.toml",
     ROOT / "urdf" / "cable_arm_2dof_2n.cables.toml", 20.0, 1.0),
    ("3-DOF n+1", ROOT / "benchmarks" / "cables_3dof_n1.toml", None, 20.0, 0.6),
)


def main() -> None:
    warnings.simplefilter("ignore")
    print("| arm | duration [s] | slack samples | kinks (reference) | max abs(q − q_ref) [rad] |")
    print("|---|---|---|---|---|")
    for label, scen, routing_file, amp, duration in CASES:
        sc = load_scenario(scen)
        n = sc.build_arm().n_joints
        dist = CosineDisturbance(amp, 5.0, n)
        run = run_cable_scenario(sc, "tdc", routing_file, duration, dist)
        arm = load_arm(sc.arm, transmission=routing_file) if routing_file else sc.build_arm()
        plant = CablePlant(arm, arm.routing)
        q0 = run.q[0]
        hold = TensionDistribution(arm.routing)(arm.gravity(q0))
        x0 = plant.equilibrium_state(q0, hold.tensions).x
        t0 = time.perf_counter()
        xs, kinks = integrate_cables_reference(plant, x0, run.cables.motor_torque[:-1],
                                               run.dt, np.array([dist(t) for t in run.t[:-1]]))
        err = float(np.max(np.abs(xs[:, :n] - run.q)))
        print(f"| {label} | {duration:g} | {int(run.cables.slack.sum())} | {kinks} | "
              f"{err:.2g} |  (reference {time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
