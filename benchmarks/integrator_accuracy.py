"""Integrator accuracy and cost: `FlexiblePlant` against SciPy DOP853 (rtol 1e-11), one table.

Problems (the paper's 2-DOF arm and transmission, Coulomb friction F_c tanh(q̇/v_s) with
v_s = 0.01 rad/s, ZOH at 1 ms; the reference restarted at every sample with the same inputs):

* ``open-loop+dist``: 5 s open loop from rest hanging down, torques g(q0) + (1.0, 0.2) sin(2π
  0.4 t) N·m and the paper's disturbance 0.5 cos(5 t_k) N·m held over each period; both joints
  swing tens of degrees and reverse several times (issue 12's problem).
* ``open-loop``: the same without the disturbance (the problem of tests/test_plant.py).
* ``closed-loop``: the paper case (benchmarks/paper_2dof.toml, AST-MFTSM) for its first 5 s;
  the reference runs the same controller on
  :class:`cdm_arm.plant.reference_solution.ReferencePlant`.

Rows: every integrator mode measured in this run: error-controlled (``ec``, rtol = atol as
given), fixed steps (``xN``: N equal steps per period), classical RK4 with N sub-steps.
Columns: max |q − q_ref| [rad] over the run, accepted sub-steps (total and most in one period),
rejected sub-steps, Pinocchio calls per period (``aba`` + ``computeABADerivatives``), the floor
those calls cost (µs per period, each call's cost measured through cdm_arm.plant.native), the NumPy
plant's measured µs per period (``step_info``, the reference) and the compiled plant's
(``FlexiblePlant.rollout``, the fused engine's kernels; open loop only).

Rows with ``reuse`` N > 1 keep the link derivatives ∂q̈/∂q, ∂q̈/∂q̇ for up to N steps (the
default, FlexiblePlant's ``jacobian_reuse``); M⁻¹ and the friction slope, the stiff terms, are
of every step's start. A second table (``--w-study``, default on) shows why M⁻¹ is not
reused: a W-method keeping the *whole* Jacobian for N periods (the plant's own `jacobian` /
`derivative`, on the first problem) loses the 1e-6 rad, its error estimate blind to it.

Run: `.venv/bin/python benchmarks/integrator_accuracy.py [--quick]` (about 3 minutes).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.linalg import lu_factor, lu_solve

from cdm_arm import FlexiblePlant, load_arm
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.plant.flexible import DEFAULT_METHOD, DEFAULT_SUBSTEPS
from cdm_arm.plant.reference_solution import ReferencePlant, integrate_reference, sub_stepped_rk4
from cdm_arm.plant.step_control import StepControl
from cdm_arm.plant.tableaus import TABLEAUS
from cdm_arm.simulation.closed_loop import simulate

ROOT = Path(__file__).resolve().parent.parent
DT, DURATION = 1e-3, 5.0


@dataclass
class Problem:
    name: str
    arm: object
    x0: np.ndarray
    taus: np.ndarray | None  # open loop: (K, n) torques; closed loop: None
    tds: np.ndarray | None
    ref_q: np.ndarray  # (K + 1, n)


def open_loop(arm, disturbance: bool) -> Problem:
    q0 = np.array([-np.pi / 2, 0.0])
    t = np.arange(round(DURATION / DT)) * DT
    taus = arm.gravity(q0) + np.array([1.0, 0.2]) * np.sin(2 * np.pi * 0.4 * t)[:, None]
    tds = (0.5 * np.cos(5.0 * t)[:, None] * np.ones(2)) if disturbance else np.zeros_like(taus)
    x0 = FlexiblePlant(arm).equilibrium_state(q0).x
    ref = integrate_reference(arm.model, arm.transmission, x0, taus, DT, tau_d=tds,
                              rtol=1e-11, atol=1e-12)
    return Problem("open-loop+dist" if disturbance else "open-loop", arm, x0, taus, tds,
                   ref[:, :2])


def closed_loop_inputs():
    sc = load_scenario(ROOT / "benchmarks" / "paper_2dof.toml")
    return {**sc.simulation_inputs("astmftsm"), "duration": DURATION, "progress": False}


def closed_loop() -> Problem:
    inp = closed_loop_inputs()
    res = simulate(**{**inp, "plant": ReferencePlant(inp["arm"])})
    return Problem("closed-loop", inp["arm"], np.array([]), None, None, res.q)


class Counting(FlexiblePlant):
    """FlexiblePlant that keeps the StepInfo of every step (for the closed loop) and counts
    its Jacobians: with the link derivatives evaluated (computeABADerivatives) or reused
    (aba + computeMinverse)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.infos = []
        self.fresh = self.reused = 0

    def _linearise(self, x, tau_m, tau_d, links):
        if links is None:
            self.fresh += 1
        else:
            self.reused += 1
        return super()._linearise(x, tau_m, tau_d, links)

    def step_info(self, state, tau_m, dt, tau_d=None):
        new, info = super().step_info(state, tau_m, dt, tau_d)
        self.infos.append(info)
        return new, info

    def step(self, state, tau_m, dt, tau_d=None):
        return self.step_info(state, tau_m, dt, tau_d)[0]


def run_plant(prob: Problem, method: str, substeps: int | None, tol: float | None,
              reuse: int | None = None):
    """(max error, accepted, most per period, rejected, Pinocchio calls per period, NumPy µs
    per period, compiled µs per period (open loop: FlexiblePlant.rollout) or None)."""
    control = None if tol is None else StepControl(rtol=tol, atol=tol)
    plant = Counting(prob.arm, method, substeps, control, backend="numpy",
                     jacobian_reuse=reuse)
    compiled_us = None
    if prob.taus is not None:
        fast = FlexiblePlant(prob.arm, method, substeps, control, jacobian_reuse=reuse)
        s0 = fast.equilibrium_state(prob.x0[:2])
        fast.rollout(s0, prob.taus[:10], DT, prob.tds[:10])  # compile / load the kernels
        t0 = time.perf_counter()
        fast.rollout(s0, prob.taus, DT, prob.tds)
        compiled_us = (time.perf_counter() - t0) / len(prob.taus) * 1e6
    t0 = time.perf_counter()
    if prob.taus is None:
        res = simulate(**{**closed_loop_inputs(), "plant": plant})
        q = res.q
    else:
        s = plant.equilibrium_state(prob.x0[:2])
        qs = [s.q]
        for tau, td in zip(prob.taus, prob.tds, strict=True):
            s = plant.step(s, tau, DT, td)
            qs.append(s.q)
        q = np.array(qs)
    wall = time.perf_counter() - t0
    acc = np.array([i.substeps for i in plant.infos])
    rej = sum(i.rejected for i in plant.infos)
    tab = TABLEAUS[method]
    K = len(plant.infos)
    tried = acc.sum() + rej
    # (aba, aba + computeMinverse, computeABADerivatives) per period
    calls = ((tab.evaluations - 1) * tried / K, plant.reused / K, plant.fresh / K)
    return (np.abs(q - prob.ref_q).max(), acc.sum(), acc.max(), rej, calls, wall / K * 1e6,
            compiled_us)


def call_costs(arm) -> tuple[float, float, float] | None:
    """µs per native aba, aba + computeMinverse and computeABADerivatives (compiled loop), or
    None."""
    import numba as nb

    from cdm_arm.plant import native
    from cdm_arm.plant.kernels.pointers import _c_call6

    lib = native.load()
    if lib is None:
        return None
    nm = lib.model(arm.model)
    d = nm.new_data()
    n = arm.n_joints
    q, v, tau = np.full(n, 0.1), np.full(n, 0.2), np.full(n, 0.3)
    out = np.zeros(n + 3 * n * n)

    @nb.njit
    def loop(f, m, d, q, v, t, o, reps):
        for _ in range(reps):
            _c_call6(f, m, d, q, v, t, o)

    costs = []
    for fn in (lib.aba_address, lib.aba_minv_address, lib.derivatives_address):
        args = (fn, nm.handle, d, q.ctypes.data, v.ctypes.data, tau.ctypes.data,
                out.ctypes.data)
        loop(*args, 10)
        best = np.inf
        for _ in range(5):
            t0 = time.perf_counter()
            loop(*args, 50_000)
            best = min(best, (time.perf_counter() - t0) / 50_000 * 1e6)
        costs.append(best)
    return costs[0], costs[1], costs[2]


def w_method(plant: FlexiblePlant, prob: Problem, refresh: int, tol: float):
    """Error-controlled W-method steps on ``prob`` with the Jacobian (and its LU, while h is
    unchanged) refreshed every ``refresh`` periods and after a rejected sub-step; returns
    (max error, accepted, rejected, aba per period, derivatives per period)."""
    tab, ctl = plant.tableau, StepControl(rtol=tol, atol=tol)
    exponent = -1.0 / (tab.embedded_order + 1)
    x = prob.x0.copy()
    qs = [x[:2].copy()]
    jac = lu = None
    lu_h = None
    n_aba = n_der = accepted = rejected = 0
    for k, (u, d) in enumerate(zip(prob.taus, prob.tds, strict=True)):
        done, h = 0.0, DT
        if k % refresh == 0:
            jac = None
        while True:
            last = h >= (DT - done) * (1 - 1e-12)
            h = DT - done if last else h
            if jac is None:
                jac, f0 = plant.jacobian(x, u, d)
                n_der += 1
                lu = None
            else:
                f0 = plant.derivative(x, u, d)
                n_aba += 1
            if lu is None or lu_h != h:
                lhs = -jac
                lhs[np.diag_indices_from(lhs)] += 1.0 / (h * tab.gamma)
                lu, lu_h = lu_factor(lhs), h
            ks, x_new, err, f = [], x.copy(), np.zeros_like(x), f0
            for i in range(tab.stages):
                if i > 0 and tab.new_evaluation(i):
                    f = plant.derivative(x + sum(tab.a[i, j] * ks[j] for j in range(i)), u, d)
                    n_aba += 1
                kk = lu_solve(lu, f + sum((tab.c[i, j] / h) * ks[j] for j in range(i)))
                ks.append(kk)
                x_new += tab.m[i] * kk
                err += (tab.m[i] - tab.m_hat[i]) * kk
            norm = np.sqrt(np.mean((err / (ctl.atol + ctl.rtol * np.maximum(abs(x), abs(x_new))))
                                   ** 2))
            factor = min(ctl.max_growth, max(ctl.max_shrink, ctl.safety * norm**exponent))
            if norm <= 1.0:
                accepted += 1
                x = x_new
                if last:
                    break
                done += h
                h *= factor
            else:
                rejected += 1
                h *= min(1.0, factor)
                jac = None
        qs.append(x[:2].copy())
    K = len(prob.taus)
    return (np.abs(np.array(qs) - prob.ref_q).max(), accepted, rejected, n_aba / K, n_der / K)


def variants(arm, count: int, seed: int = 0) -> None:
    """The default plant (and the same at rtol = atol = 1e-6) against DOP853 on ``count``
    random 5 s open-loop problems with friction and a cosine disturbance."""
    rng = np.random.default_rng(seed)
    print(f"\n## {count} random open-loop problems (seed {seed}): q0, torque g(q0) + a sin(2π f "
          "t), disturbance d cos(w t) drawn; swing = range of q over the run")
    print(f"{'case':>4s} {'q0':>14s} {'a':>12s} {'f Hz':>5s} {'d':>5s} {'w':>5s} "
          f"{'swing deg':>12s} {'default':>9s} {'sub/per':>7s} {'tol 1e-6':>9s} {'sub/per':>7s}")
    for case in range(count):
        q0 = np.array([rng.uniform(-2, 0), rng.uniform(-1, 1)])
        amp = np.array([rng.uniform(0.5, 2.0), rng.uniform(0.1, 0.6)])
        f, da, dw = rng.uniform(0.2, 1.5), rng.uniform(0.2, 1.0), rng.uniform(2, 12)
        t = np.arange(round(DURATION / DT)) * DT
        taus = arm.gravity(q0) + amp * np.sin(2 * np.pi * f * t)[:, None]
        tds = da * np.cos(dw * t)[:, None] * np.ones(2)
        x0 = FlexiblePlant(arm).equilibrium_state(q0).x
        ref = integrate_reference(arm.model, arm.transmission, x0, taus, DT, tau_d=tds,
                                  rtol=1e-11, atol=1e-12)
        cols = []
        for control in (None, StepControl(rtol=1e-6, atol=1e-6)):
            plant = FlexiblePlant(arm, control=control)
            r = plant.rollout(plant.equilibrium_state(q0), taus, DT, tds)
            cols.append((np.abs(r.x[:, :2] - ref[:, :2]).max(), r.substeps / len(taus)))
        swing = np.degrees(np.ptp(ref[:, :2], axis=0))
        print(f"{case:4d} {np.array2string(q0, precision=2):>14s} "
              f"{np.array2string(amp, precision=2):>12s} {f:5.2f} {da:5.2f} {dw:5.1f} "
              f"{np.array2string(swing, precision=0):>12s} {cols[0][0]:9.2e} {cols[0][1]:7.2f} "
              f"{cols[1][0]:9.2e} {cols[1][1]:7.2f}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="first problem only, fewer rows")
    ap.add_argument("--no-w-study", action="store_true")
    ap.add_argument("--variants", type=int, default=0, metavar="N",
                    help="also N random open-loop problems like the first one (start, torque "
                    "amplitude and frequency, disturbance amplitude and frequency drawn), at the "
                    "default tolerance and at 1e-6")
    args = ap.parse_args()
    arm = load_arm(ROOT / "urdf" / "cable_arm_2dof.urdf")
    costs = call_costs(arm)
    print(f"# integrator_accuracy  {time.strftime('%Y-%m-%d %H:%M')}  {platform.machine()}  "
          f"{os.cpu_count()} cores  python {platform.python_version()}  "
          f"load {os.getloadavg()[0]:.2f}")
    print(f"# {DURATION} s, dt = {DT} s, reference DOP853 rtol 1e-11 atol 1e-12 restarted per "
          "sample; default StepControl: "
          f"rtol = {StepControl().rtol:g}, atol = {StepControl().atol:g}")
    if costs:
        print(f"# native call cost: aba {costs[0]:.2f} µs, aba + computeMinverse "
              f"{costs[1]:.2f} µs, computeABADerivatives {costs[2]:.2f} µs (compiled loop, "
              "this machine)")
    problems = [open_loop(arm, True)]
    if not args.quick:
        problems += [open_loop(arm, False), closed_loop()]
    # (method, fixed sub-steps or None, tolerance, jacobian_reuse or None: the default)
    rows: list[tuple[str, int | None, float | None, int | None]] = [
        ("ros34pw2", None, 1e-5, None), ("ros34pw2", None, 1e-5, 0),
        ("ros34pw2", None, 1e-5, 1000), ("ros3pw", None, 1e-5, None),
        ("rodas4", None, 1e-5, None), ("rodas4", None, 1e-6, None),
        ("rodas3", None, 1e-5, None), ("rodas4", 1, None, None), ("rodas4", 4, None, None),
        ("ros34pw2", 1, None, None), ("ros34pw2", 1, None, 0),
    ]
    if args.quick:
        rows = rows[:2] + rows[4:5] + rows[7:8]
    print(f"\n{'problem':15s} {'method':9s} {'mode':9s} {'reuse':>5s} {'max|q-q_ref|':>12s} "
          f"{'substeps':>9s} {'max/per':>7s} {'rejected':>8s} {'aba/per':>7s} {'a+M/per':>7s} "
          f"{'der/per':>7s} {'floor µs':>8s} {'numpy µs':>8s} {'comp. µs':>8s}")
    for prob in problems:
        for method, sub, tol, reuse in rows:
            err, acc, mx, rej, (aba, abm, der), us, cus = run_plant(prob, method, sub, tol,
                                                                    reuse)
            floor = (f"{aba * costs[0] + abm * costs[1] + der * costs[2]:8.2f}" if costs
                     else f"{'-':>8s}")
            mode = f"ec {tol:.0e}" if sub is None else f"x{sub}"
            r = FlexiblePlant(prob.arm, method, jacobian_reuse=reuse).jacobian_reuse
            default = (method == DEFAULT_METHOD and sub is None and tol == StepControl().rtol
                       and DEFAULT_SUBSTEPS is None and reuse is None)
            comp = f"{cus:8.1f}" if cus is not None else f"{'-':>8s}"
            print(f"{prob.name:15s} {method:9s} {mode:9s} {r:5d} {err:12.2e} {acc:9d} {mx:7d} "
                  f"{rej:8d} {aba:7.2f} {abm:7.2f} {der:7.2f} {floor} {us:8.1f} {comp}"
                  + ("  <- default" if default else ""))
        if prob.taus is not None:
            for sub in (10, 20):
                t0 = time.perf_counter()
                with np.errstate(all="ignore"):
                    xs = sub_stepped_rk4(arm.model, arm.transmission, prob.x0, prob.taus, DT,
                                         sub, tau_d=prob.tds)
                us = (time.perf_counter() - t0) / len(prob.taus) * 1e6
                err = np.abs(xs[:, :2] - prob.ref_q).max()
                label = f"{err:12.2e}" if np.isfinite(err) and err < 1 else f"{'diverges':>12s}"
                floor = f"{4 * sub * costs[0]:8.2f}" if costs else f"{'-':>8s}"
                print(f"{prob.name:15s} {'rk4':9s} {f'x{sub}':9s} {'-':>5s} {label} "
                      f"{sub * len(prob.taus):9d} {sub:7d} {0:8d} {4.0 * sub:7.2f} {0.0:7.2f} "
                      f"{0.0:7.2f} {floor} {us:8.1f} {'-':>8s}")
    if args.variants:
        variants(arm, args.variants)
    if args.no_w_study:
        return
    prob = problems[0]
    print(f"\n## whole-Jacobian reuse (W-method), {prob.name}: the Jacobian, M⁻¹ included, "
          "refreshed every N periods and after a rejection")
    print(f"{'method':9s} {'tol':>6s} {'N':>3s} {'max|q-q_ref|':>12s} {'substeps':>9s} "
          f"{'rejected':>8s} {'aba/per':>7s} {'der/per':>7s} {'floor µs':>8s}")
    for method in ("ros34pw2", "ros3pw"):
        plant = FlexiblePlant(arm, method)
        for refresh in (1, 2, 5, 10):
            err, acc, rej, aba, der = w_method(plant, prob, refresh, 1e-5)
            floor = f"{aba * costs[0] + der * costs[2]:8.2f}" if costs else f"{'-':>8s}"
            print(f"{method:9s} {1e-5:6.0e} {refresh:3d} {err:12.2e} {acc:9d} {rej:8d} "
                  f"{aba:7.2f} {der:7.2f} {floor}")


if __name__ == "__main__":
    main()
