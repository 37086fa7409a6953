"""CPU cost of one 1 ms control period: the closed loop on the fused engine (AST-MFTSM on the
paper case, UR5 and Panda scenarios; the whole `simulate_fast` call, best of 2) with the
sub-steps it took, and `FlexiblePlant.step` called from a Python loop on the 2-DOF arm
(20 000 steps holding torque + 0.01 N·m, best of 5).

    .venv/bin/python benchmarks/period_cost.py [--breakdown] [--repeat SCENARIO:N]

``--repeat ur5_envelope:80`` only runs that scenario's closed loop N times (for a sampling
profiler: ``perf record -D 5000 ...`` leaves the imports out). ``--breakdown`` splits each
closed loop's period (issue 25, item 3): the Pinocchio floor (the native calls the sub-steps
make, at their cost measured here in a compiled loop: per ROS34PW2 sub-step one ``aba`` +
``computeMinverse`` and three ``aba``, ``computeABADerivatives`` once per ``jacobian_reuse``
sub-steps), the control law (the scenario controller's compiled law and ``applied`` called in a
compiled loop on the run's own samples), and the rest (stage algebra, the n × n solve, error
control, recording, metrics, the call's set-up).

CPU time of this process (`time.process_time`): less disturbed by other processes than wall
time, still noisy on a loaded machine; compare rows of one run, or runs interleaved.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

import numba as nb
import numpy as np

from cdm_arm import FlexiblePlant, load_arm
from cdm_arm.engine import simulate_fast
from cdm_arm.experiment.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
CASES = ("paper_2dof", "ur5_envelope", "panda_envelope")


def closed_loop(name: str, controller: str = "astmftsm") -> tuple[float, dict]:
    """(CPU µs per period, the integrator's counts) of the scenario's closed loop."""
    us, integ, _ = closed_loop_run(name, controller)
    return us, integ


def closed_loop_run(name: str, controller: str = "astmftsm") -> tuple[float, dict, tuple]:
    """(CPU µs per period, the integrator's counts, (inputs, result)) of the closed loop."""
    sc = load_scenario(ROOT / "benchmarks" / f"{name}.toml")
    inp = {**sc.simulation_inputs(controller), "progress": False}
    simulate_fast(**{**inp, "duration": 0.01})
    best, res = np.inf, None
    for _ in range(2):
        c0 = time.process_time()
        res = simulate_fast(**inp)
        best = min(best, time.process_time() - c0)
    return best / (len(res.t) - 1) * 1e6, res.meta["integrator"], (inp, res)


@nb.njit
def _law_loop(law, applied, P, X, Q, DQ, REF, ENV, dt, reps):
    n = Q.shape[1]
    tau, diag = np.zeros(n), np.zeros((2, n))
    for _ in range(reps):
        for k in range(Q.shape[0]):
            law(k * dt, dt, Q[k], DQ[k], REF[k], ENV[k], P, X, tau, diag)
            applied(P, X, tau)


def law_cost(inp: dict, res: object) -> float:
    """CPU µs per law + applied call, on the run's own measured samples."""
    from cdm_arm.engine.sampling import sample_envelope, sample_reference

    ctrl = inp["controller"]
    cls = type(ctrl)
    t = res.t
    Q, DQ = np.ascontiguousarray(res.q), np.ascontiguousarray(res.dq)
    REF = np.ascontiguousarray(sample_reference(inp["reference"], t))
    ENV = np.ascontiguousarray(sample_envelope(inp["envelope"], t))
    q0 = Q[0]
    X0 = np.ascontiguousarray(ctrl.initial_state(q0, inp["arm"].gravity(q0)), dtype=float)
    _law_loop(cls.law, cls.applied_law, ctrl.P, X0.copy(), Q[:10], DQ[:10], REF, ENV,
              inp["dt"], 1)
    best = np.inf
    for _ in range(3):
        c0 = time.process_time()
        _law_loop(cls.law, cls.applied_law, ctrl.P, X0.copy(), Q, DQ, REF, ENV, inp["dt"], 1)
        best = min(best, time.process_time() - c0)
    return best / len(t) * 1e6


def breakdown(name: str) -> None:
    """Print the split of one closed-loop period (see the module docstring)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from integrator_accuracy import call_costs

    us, integ, (inp, res) = closed_loop_run(name)
    plant = inp["plant"]
    costs = call_costs(inp["arm"])
    if costs is None:
        print(f"{name}: no native shim, no floor")
        return
    aba, abm, der = costs
    periods = len(res.t) - 1
    sub = (integ["substeps_total"] + integ["rejected"]) / periods
    tab = plant.tableau
    evals = sum(tab.new_evaluation(i) for i in range(tab.stages))
    reuse = plant.jacobian_reuse
    first = abm + der / reuse if reuse > 1 else der
    floor = sub * (first + (evals - 1) * aba)
    law = law_cost(inp, res)
    rest = us - floor - law
    print(f"{name:<16} {us:6.2f} µs/period = Pinocchio {floor:5.2f} ({100 * floor / us:3.0f} %)"
          f" + law {law:5.2f} ({100 * law / us:3.0f} %) + rest {rest:5.2f} "
          f"({100 * rest / us:3.0f} %); {sub:.3f} sub-steps/period, native aba {aba:.2f}, "
          f"aba+Minv {abm:.2f}, derivatives {der:.2f} µs", flush=True)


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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--breakdown", action="store_true",
                    help="only the split of each closed-loop period (Pinocchio, law, rest)")
    ap.add_argument("--repeat", default=None, metavar="SCENARIO:N",
                    help="only run SCENARIO's closed loop N times (for a profiler)")
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    if a.repeat:
        name, times = a.repeat.split(":")
        sc = load_scenario(ROOT / "benchmarks" / f"{name}.toml")
        inp = {**sc.simulation_inputs("astmftsm"), "progress": False}
        simulate_fast(**{**inp, "duration": 0.01})
        for _ in range(int(times)):
            simulate_fast(**inp)
        return 0
    print(f"# period_cost, load {os.getloadavg()[0]:.1f}")
    if a.breakdown:
        for name in CASES:
            breakdown(name)
        print(f"# load at the end {os.getloadavg()[0]:.1f}")
        return 0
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
