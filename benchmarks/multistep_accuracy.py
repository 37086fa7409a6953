"""The multistep method abm6 (cdm_arm.plant.multistep): the stability boundary of Adams PECE,
the stiffness its selection reads on the shipped arms, and its accuracy and cost against a
tight RODAS4 run (rtol = atol = 1e-12) for a few error tolerances: the scenario closed loops
(AST-MFTSM, UR5 and Panda, 8 s; the whole `simulate_fast` call, CPU time, best of 2) and the
UR5 open loop with Coulomb friction (velocity reversals) and two steps of τ_d (2 s).

    .venv/bin/python benchmarks/multistep_accuracy.py [--tols 1e-7,1e-8,1e-9]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import warnings
from pathlib import Path

import numpy as np

from cdm_arm import FlexiblePlant, load_arm
from cdm_arm.engine import simulate_fast
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.plant import multistep
from cdm_arm.plant.multistep import MULTISTEP, adams_weights
from cdm_arm.plant.step_control import StepControl

ROOT = Path(__file__).resolve().parent.parent
TIGHT = StepControl(rtol=1e-12, atol=1e-12)


def stability_radius(order: int, angle_deg: float) -> float:
    """The largest r with ABM PECE stable for every hλ = ρ e^(iθ), ρ <= r (steps of 0.005)."""
    ab, am, _ = adams_weights(order)
    d = np.exp(1j * np.deg2rad(angle_deg))
    m = order + 1
    r = 0.0
    for rho in np.arange(0.005, 3.0, 0.005):
        z = rho * d
        yp = np.zeros(m, complex)  # state [y_n, h f_n, ..., h f_n-p+1]
        yp[0] = 1.0
        yp[1:] += ab
        yc = np.zeros(m, complex)
        yc[0] = 1.0
        yc += am[0] * z * yp
        yc[1:order] += am[1:]
        M = np.zeros((m, m), complex)
        M[0], M[1] = yc, z * yc
        for k in range(2, m):
            M[k, k - 1] = 1.0
        if np.abs(np.linalg.eigvals(M)).max() > 1.0 + 1e-12:
            break
        r = rho
    return r


def with_tol(tol: float) -> None:
    multistep.MULTISTEP["abm6"] = dataclasses.replace(MULTISTEP["abm6"], rtol=tol, atol=tol)


def closed_loop(name: str, tols: list[float]) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = load_scenario(ROOT / "benchmarks" / f"{name}.toml")
        inp = {**sc.simulation_inputs("astmftsm"), "progress": False}
    arm = inp["arm"]
    k1 = int(round(min(float(sc.data["trajectory"]["t1"]), inp["duration"]) / inp["dt"]))
    ref = simulate_fast(**{**inp, "plant": FlexiblePlant(arm, "rodas4", None, TIGHT)}).q
    plant0 = FlexiblePlant(arm, "abm6")
    x0 = plant0.equilibrium_state(inp["reference"](0.0).q).x
    print(f"\n## {name}: h |λ|max at the start (q̇ = 0) "
          f"{MULTISTEP['abm6'].stiffness(plant0, x0, inp['dt']):.3f}")
    print(f"{'run':<22} {'µs/period':>9} {'max move':>9} {'at end':>9} {'abm6 steps':>10} "
          f"{'rejected':>8}")
    for label, tol in [("ros34pw2 (default)", None)] + [(f"abm6 {t:g}", t) for t in tols]:
        if tol is not None:
            with_tol(tol)
        plant = FlexiblePlant(arm, "ros34pw2" if tol is None else "abm6")
        simulate_fast(**{**inp, "plant": plant, "duration": 0.01})
        best, res = np.inf, None
        for _ in range(2):
            c0 = time.process_time()
            res = simulate_fast(**{**inp, "plant": plant})
            best = min(best, time.process_time() - c0)
        d = np.abs(res.q - ref).max(axis=1)
        meta = res.meta["integrator"]
        print(f"{label:<22} {best / (len(res.t) - 1) * 1e6:>9.2f} {d[:k1 + 1].max():>9.1e} "
              f"{d[-1]:>9.1e} {meta.get('multistep_steps', 0):>10} "
              f"{meta.get('multistep_rejected', 0):>8}", flush=True)


def open_loop(tols: list[float]) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        arm = load_arm("ur5")
    n = arm.n_joints
    arm = arm.with_transmission(arm.transmission.replace(
        coulomb_friction=np.full(n, 0.01), viscous_friction=np.full(n, 0.01)))
    q0 = np.array([0.0, -1.2, 1.0, -1.0, 0.5, 0.3])
    t = np.arange(2000) * 1e-3
    taus = arm.gravity(q0) + 0.3 * np.diag(arm.mass_matrix(q0)) * np.sin(3 * np.pi * t)[:, None]
    tds = np.zeros_like(taus)
    tds[700:, 1], tds[1300:, 2] = 3.0, -2.0
    s0 = FlexiblePlant(arm).equilibrium_state(q0)
    ref = FlexiblePlant(arm, "rodas4", None, TIGHT).rollout(s0, taus, 1e-3, tds)
    rev = int(np.count_nonzero(np.diff(np.sign(ref.dq), axis=0)))
    print(f"\n## UR5 open loop, F_c = 0.01 N·m (v_s = 0.01 rad/s; {rev} velocity reversals), "
          "τ_d steps at 0.7 s and 1.3 s, 2 s")
    print(f"{'run':<22} {'µs/period':>9} {'max |q - q_ref|':>15}")
    for label, tol in [("ros34pw2 (default)", None)] + [(f"abm6 {t:g}", t) for t in tols]:
        if tol is not None:
            with_tol(tol)
        plant = FlexiblePlant(arm, "ros34pw2" if tol is None else "abm6")
        plant.rollout(s0, taus[:10], 1e-3, tds[:10])
        c0 = time.process_time()
        out = plant.rollout(s0, taus, 1e-3, tds)
        cpu = time.process_time() - c0
        print(f"{label:<22} {cpu / len(taus) * 1e6:>9.2f} "
              f"{np.abs(out.q - ref.q).max():>15.1e}", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tols", default="1e-7,1e-8,1e-9")
    args = ap.parse_args(argv)
    tols = [float(v) for v in args.tols.split(",")]
    default = MULTISTEP["abm6"]
    angles = [90, 100, 120, 135, 150, 180]
    print("# ABM PECE stability radius |hλ| by direction (degrees from the positive real axis)")
    print("order " + " ".join(f"{a:>6}" for a in angles))
    for p in (4, 5, 6, 7):
        print(f"{p:>5} " + " ".join(f"{stability_radius(p, a):>6.3f}" for a in angles))
    try:
        for name in ("ur5_envelope", "panda_envelope"):
            closed_loop(name, tols)
        open_loop(tols)
    finally:
        multistep.MULTISTEP["abm6"] = default
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
