"""cdm_arm against MuJoCo on the same ODE and the same control law (issue 25).

The MuJoCo model is built from each arm's own Pinocchio model and transmission
(``benchmarks/mujoco_model.py``: link bodies, rotor bodies, the cable as a fixed tendon, the
tanh friction as a compiled ``mjcb_passive``); its accelerations are checked against
``FlexiblePlant.derivative`` on random states first (printed). The closed loop on MuJoCo is one
compiled (numba) loop: every 1 ms it reads q, q̇, calls the scenario controller's own compiled
law (the function the fused engine calls), holds τ_m and τ_d = the scenario's disturbance at
the sample time, and calls ``mj_step`` k times by its C address (no Python in the loop), as
the fused engine holds the inputs over its sub-steps.

Cases: the paper case (``paper_2dof.toml``, 20 s), UR5 (``ur5_envelope.toml``, 8 s), Panda
(``panda_envelope.toml``, 8 s), AST-MFTSM; with ``--chains``, generated serial chains
(``benchmarks/chain_scaling.py``'s, TDC on ``benchmarks/any_arm.py``'s scenario, 1 s), where
RK4 is timed from its stability floor (the eigenvalues of ∂f/∂x at the start). Runs: cdm_arm's
default integrator (the scenario's plant, ``simulate_fast``), MuJoCo RK4 at k sub-steps per ms,
MuJoCo implicitfast at k sub-steps. Each against a tight cdm_arm run (RODAS4, rtol = atol =
1e-12): max |q − q_tight| over the joints at the end of the move (the trajectory's t1), the
largest over the move, at the end of the run, and the RMS over the whole run. CPU time of this
process (``time.process_time``) of the whole call (cdm_arm: ``simulate_fast``; MuJoCo: reset,
state, the loop), best of ``--repeats`` rounds, the rounds interleaved (every run of every case
once per round); "x cdm" is the run's time over cdm_arm's default in the same case.

    .venv/bin/python benchmarks/mujoco_compare.py [--cases paper_2dof,ur5_envelope,...]
        [--rk4 1,2,4,8,10,12,16,24] [--implicit 1,2,4] [--cdm default,rodas3,rodas4]
        [--open-loop] [--chains 12,20,30] [--repeats 3]

MuJoCo is the optional extra ``bench``: without it this prints how to install it and exits 0.
"""

from __future__ import annotations

import argparse
import ctypes
import datetime
import math
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numba as nb
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from cdm_arm.engine import simulate_fast
from cdm_arm.engine.sampling import disturbance_params, sample_envelope, sample_reference
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.plant.flexible import FlexiblePlant, StepControl

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mujoco_model as mm  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
CASES = ("paper_2dof", "ur5_envelope", "panda_envelope")


@intrinsic
def _c_call2(typingctx, fn, a0, a1):  # noqa: ARG001 - intrinsic signature
    """Call the C function at address ``fn`` with two pointer arguments (``mj_step(m, d)``)."""
    sig = types.void(types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, args):  # noqa: ARG001
        i64 = ir.IntType(64)
        fnty = ir.FunctionType(ir.VoidType(), [i64, i64])
        builder.call(builder.inttoptr(args[0], fnty.as_pointer()), [args[1], args[2]])
        return context.get_dummy_value()

    return sig, codegen


@nb.njit
def _mj_loop(step, m, d, k_sub, qpos, qvel, qfrc, q_adr, v_adr, w_adr, law, applied, P, X,
             REF, ENV, DIST, dt, Q, DQ, TAU):
    """The closed loop on MuJoCo: sample k reads q, q̇ (recorded), runs the law, tells it the
    applied torque, holds τ_m and −τ_d in ``qfrc_applied`` and calls ``mj_step`` k_sub times."""
    K = Q.shape[0] - 1
    n = q_adr.size
    qm, dqm, tau = np.empty(n), np.empty(n), np.empty(n)
    diag = np.zeros((2, n))
    for k in range(K + 1):
        t = k * dt
        for j in range(n):
            qm[j] = qpos[q_adr[j]]
            dqm[j] = qvel[v_adr[j]]
            Q[k, j] = qm[j]
            DQ[k, j] = dqm[j]
        law(t, dt, qm, dqm, REF[k], ENV[k], P, X, tau, diag)
        for j in range(n):
            TAU[k, j] = tau[j]
        applied(P, X, TAU[k])
        if k == K:
            break
        for j in range(n):
            qfrc[v_adr[j]] = -(DIST[0, j] * math.cos(DIST[1, j] * t + DIST[2, j]) + DIST[3, j])
            qfrc[w_adr[j]] = tau[j]
        for _ in range(k_sub):
            _c_call2(step, m, d)


class Case:
    """One scenario: its inputs, the tight reference, the MuJoCo model and what a run needs."""

    def __init__(self, name: str, controller: str, sc: Any = None,
                 duration: float | None = None) -> None:
        sc = sc or load_scenario(ROOT / "benchmarks" / f"{name}.toml")
        self.name = name
        self.inp = {**sc.simulation_inputs(controller), "progress": False}
        if duration is not None:
            self.inp["duration"] = duration
        self.t_move = min(float(sc.data["trajectory"]["t1"]), float(self.inp["duration"]))
        inp = self.inp
        arm, dt = inp["arm"], inp["dt"]
        self.n = arm.n_joints
        self.K = int(round(inp["duration"] / dt))
        t = np.arange(self.K + 1) * dt
        self.t = t
        self.k_move = int(np.argmin(np.abs(t - self.t_move)))
        self.REF = np.ascontiguousarray(sample_reference(inp["reference"], t))
        self.ENV = np.ascontiguousarray(sample_envelope(inp["envelope"], t))
        dist = disturbance_params(inp["disturbance"], self.n)
        if dist is None:
            raise ValueError(f"{name}: only a cosine (or no) disturbance is mapped")
        self.DIST = np.ascontiguousarray(dist, dtype=float)
        plant = FlexiblePlant(arm)
        self.q0 = inp["reference"](0.0).q.copy() if inp["q0"] is None else inp["q0"]
        self.x0 = plant.equilibrium_state(self.q0).x.copy()
        self.tau0 = plant.holding_torque(self.q0)
        self.mj = mm.load_mujoco(arm)
        self.lib = mm.libmujoco()
        self.step_addr = ctypes.cast(self.lib.mj_step, ctypes.c_void_p).value
        self.tight = None

    def rk4_floor(self) -> int:
        """The fewest RK4 steps per period that are stable at the start: h |λ|max <= 2.785
        (RK4's stability limit on the negative real axis), λ the eigenvalues of ∂f/∂x."""
        plant = FlexiblePlant(self.inp["arm"])
        J, _ = plant.jacobian(self.x0, self.tau0, np.zeros(self.n))
        lam = float(np.abs(np.linalg.eigvals(J)).max())
        return int(np.ceil(self.inp["dt"] * lam / 2.785))

    def run_tight(self) -> None:
        plant = FlexiblePlant(self.inp["arm"], "rodas4", substeps=None,
                              control=StepControl(rtol=1e-12, atol=1e-12))
        self.tight = simulate_fast(**{**self.inp, "plant": plant}).q

    def run_cdm(self, spec: str = "default") -> tuple[float, np.ndarray, str]:
        inp = self.inp if spec == "default" else {**self.inp,
                                                   "plant": cdm_plant(self.inp["arm"], spec)}
        c0 = time.process_time()
        res = simulate_fast(**inp)
        cpu = time.process_time() - c0
        i = res.meta["integrator"]
        return cpu, res.q, f"{i['substeps_total'] / self.K:.2f}"

    def run_mujoco(self, integrator: str, k: int) -> tuple[float, np.ndarray, str]:
        import mujoco

        m, d = self.mj.model, self.mj.data
        ctrl = self.inp["controller"]
        cls = type(ctrl)
        n, K = self.n, self.K
        Q, DQ, TAU = np.zeros((K + 1, n)), np.zeros((K + 1, n)), np.zeros((K + 1, n))
        c0 = time.process_time()
        m.opt.timestep = self.inp["dt"] / k
        m.opt.integrator = {"RK4": mujoco.mjtIntegrator.mjINT_RK4,
                            "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST}[integrator]
        self.mj.install()
        mujoco.mj_resetData(m, d)
        self.mj.set_state(self.x0, self.tau0, np.zeros(n))
        X = np.ascontiguousarray(ctrl.initial_state(self.q0, self.tau0), dtype=float)
        _mj_loop(self.step_addr, m._address, d._address, k, d.qpos, d.qvel, d.qfrc_applied,
                 self.mj.q_adr, self.mj.v_adr, self.mj.w_adr, cls.law, cls.applied_law, ctrl.P,
                 X, self.REF, self.ENV, self.DIST, self.inp["dt"], Q, DQ, TAU)
        cpu = time.process_time() - c0
        return cpu, Q, f"{k}"

    def errors(self, q: np.ndarray) -> tuple[float, float, float, float]:
        """(at the end of the move, max over the move, at the end, RMS over the run) of
        max |q − q_tight| over the joints [rad]."""
        d = np.abs(q - self.tight).max(axis=1)
        with np.errstate(invalid="ignore"):
            return (float(d[self.k_move]), float(d[: self.k_move + 1].max()), float(d[-1]),
                    float(np.sqrt(np.mean(d**2))))


def chain_case(n: int, folder: Path, duration: float) -> Case:
    """A generated chain of n joints (benchmarks/chain_scaling.py) on its any-arm scenario
    (benchmarks/any_arm.py: a 0.3 rad quintic per joint, automatic gains), with TDC."""
    from any_arm import any_arm_scenario
    from chain_scaling import chain_urdf

    from cdm_arm.experiment.scenario import scenario_from_mapping

    path = folder / f"chain{n}.urdf"
    path.write_text(chain_urdf(n))
    return Case(f"chain{n}", "tdc", scenario_from_mapping(any_arm_scenario(str(path), duration)))


def cdm_plant(arm: Any, spec: str) -> FlexiblePlant:
    """A cdm_arm integrator from ``method[@tol][xK]``: ``rodas4`` (error control at the
    default tolerances), ``ros34pw2@1e-9`` (rtol = atol = 1e-9), ``ros34pw2x2`` (two fixed
    sub-steps per period)."""
    method, substeps, control = spec, None, None
    if "x" in method:
        method, k = method.split("x")
        substeps = int(k)
    if "@" in method:
        method, tol = method.split("@")
        control = StepControl(rtol=float(tol), atol=float(tol))
    return FlexiblePlant(arm, method, substeps=substeps, control=control)


def open_loop(arm_name: str, specs: list[str], rk4: list[int], repeats: int) -> None:
    """The open-loop UR5 check of tests/test_plant.py (5 s from rest, holding torque plus
    0.3 diag(M(q0)) sin(2π 0.4 t), held per 1 ms period) against SciPy DOP853 at rtol 1e-12
    (``integrate_reference``): max |q − q_ref| and CPU µs per period of cdm_arm
    (``FlexiblePlant.rollout``) and of MuJoCo RK4 x k (the same inputs)."""
    import mujoco

    from cdm_arm import load_arm
    from cdm_arm.plant.reference_solution import integrate_reference

    arm = load_arm(arm_name)
    dt, K = 1e-3, 5000
    q0 = np.array([0.0, -1.2, 1.0, -1.0, 0.5, 0.3])
    amp = 0.3 * np.diag(arm.mass_matrix(q0))
    taus = arm.gravity(q0) + amp * np.sin(2 * np.pi * 0.4 * np.arange(K) * dt)[:, None]
    s0 = FlexiblePlant(arm).equilibrium_state(q0)
    ref = integrate_reference(arm.model, arm.transmission, s0.x, taus, dt)[:, :arm.n_joints]
    mj = mm.load_mujoco(arm)
    step = ctypes.cast(mm.libmujoco().mj_step, ctypes.c_void_p).value
    m, d = mj.model, mj.data
    n = arm.n_joints
    zero = np.zeros(n)

    def run_mj(k: int) -> tuple[float, np.ndarray]:
        Q = np.zeros((K + 1, n))
        c0 = time.process_time()
        m.opt.timestep = dt / k
        m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
        mj.install()
        mujoco.mj_resetData(m, d)
        mj.set_state(s0.x, zero, zero)
        _mj_open(step, m._address, d._address, k, d.qpos, d.qfrc_applied, mj.q_adr, mj.w_adr,
                 taus, Q)
        return time.process_time() - c0, Q

    def run_cdm(spec: str) -> tuple[float, np.ndarray]:
        plant = FlexiblePlant(arm) if spec == "default" else cdm_plant(arm, spec)
        plant.rollout(s0, taus[:5], dt)
        c0 = time.process_time()
        out = plant.rollout(s0, taus, dt)
        return time.process_time() - c0, out.q

    runs = ([(f"cdm_arm {s}", lambda s=s: run_cdm(s)) for s in specs]
            + [(f"MuJoCo RK4 x{k}", lambda k=k: run_mj(k)) for k in rk4])
    run_mj(1)
    best: dict[str, float] = {}
    err: dict[str, float] = {}
    for _ in range(repeats):
        for label, fn in runs:
            cpu, q = fn()
            best[label] = min(best.get(label, np.inf), cpu)
            err[label] = float(np.abs(q - ref).max())
    print(f"\n## open loop, {arm.name}, 5 s (tests/test_plant.py's UR5 check), against DOP853")
    print(f"{'run':<32} {'µs/period':>9} {'max |q - q_ref|':>15}")
    for label, _ in runs:
        print(f"{label:<32} {best[label] / K * 1e6:>9.2f} {err[label]:>15.1e}", flush=True)


@nb.njit
def _mj_open(step, m, d, k_sub, qpos, qfrc, q_adr, w_adr, TAUS, Q):
    """Open loop on MuJoCo: τ_m of period k held over k_sub steps; q recorded per period."""
    n = q_adr.size
    for k in range(TAUS.shape[0] + 1):
        for j in range(n):
            Q[k, j] = qpos[q_adr[j]]
        if k == TAUS.shape[0]:
            break
        for j in range(n):
            qfrc[w_adr[j]] = TAUS[k, j]
        for _ in range(k_sub):
            _c_call2(step, m, d)


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--controller", default="astmftsm")
    ap.add_argument("--rk4", default="1,2,4,8,10,12,16,24",
                    help="RK4 sub-steps per control period (paper case: from 2; at 1 it "
                         "diverges on the cable pole)")
    ap.add_argument("--implicit", default="1,2,4", help="implicitfast sub-steps per period")
    ap.add_argument("--cdm", default="default,rodas3,rodas4",
                    help="cdm_arm integrators, comma-separated: 'default' (the scenario's), "
                         "or method[@tol][xK], e.g. rodas3, rodas4, ros34pw2@3e-10, ros34pw2x2")
    ap.add_argument("--open-loop", action="store_true",
                    help="also the open-loop UR5 check against DOP853")
    ap.add_argument("--chains", default="",
                    help="also generated serial chains of these joint counts "
                         "(benchmarks/chain_scaling.py's, TDC on its any-arm scenario)")
    ap.add_argument("--chain-duration", type=float, default=1.0, help="[s] per chain run")
    ap.add_argument("--chain-rk4", default="auto",
                    help="RK4 sub-steps per period on the chains; auto: the stability floor "
                         "at the start and 1.5x it")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--samples", type=int, default=50,
                    help="random states of the acceleration check")
    a = ap.parse_args(argv)
    try:
        import mujoco
    except ImportError:
        print(mm.MISSING)
        return 0
    warnings.simplefilter("ignore")
    warned: list[str] = []
    mujoco.set_mju_user_warning(warned.append)  # unstable runs are marked in the tables
    stamp = f"{datetime.datetime.now():%Y-%m-%d %H:%M}"
    print(f"# mujoco_compare, MuJoCo {mujoco.__version__}, {stamp}, load "
          f"{os.getloadavg()[0]:.1f}; {a.controller}; CPU time, best of {a.repeats} "
          "interleaved rounds")
    cases = [Case(name, a.controller) for name in a.cases.split(",") if name]
    tmp = tempfile.TemporaryDirectory()
    for n in _ints(a.chains):
        cases.append(chain_case(n, Path(tmp.name), a.chain_duration))
    print("# accelerations, MuJoCo against FlexiblePlant.derivative, max relative difference "
          f"over {a.samples} random states:")
    for c in cases:
        print(f"#   {c.name:<16} {mm.check_accelerations(c.inp['arm'], a.samples):.1e}")
    runs: dict[str, list[tuple[str, Any]]] = {}
    for c in cases:
        if c.name.startswith("chain") and a.chain_rk4 == "auto":
            k0 = c.rk4_floor()
            rk4 = [k0, int(np.ceil(1.5 * k0))]
            print(f"# {c.name}: RK4 stable from {k0} steps per period (|λ|max of ∂f/∂x at the "
                  "start); timed at that and 1.5x")
        else:
            rk4 = [k for k in _ints(a.chain_rk4 if c.name.startswith("chain") else a.rk4)
                   if not (c.name.startswith("paper") and k < 2)]
        runs[c.name] = ([(f"cdm_arm {s}", lambda c=c, s=s: c.run_cdm(s))
                         for s in a.cdm.split(",")]
                        + [(f"MuJoCo RK4 x{k}", lambda c=c, k=k: c.run_mujoco("RK4", k))
                           for k in rk4]
                        + [(f"MuJoCo implicitfast x{k}",
                            lambda c=c, k=k: c.run_mujoco("implicitfast", k))
                           for k in _ints(a.implicit)])
    # Compile / load: the engine's kernels, the loop for each law, the tight references.
    for c in cases:
        simulate_fast(**{**c.inp, "duration": 0.01})
        K = c.K
        c.K = 5
        c.run_mujoco("RK4", 1)
        c.K = K
        c.run_tight()
    warned.clear()  # the warm-ups at RK4 x1 diverge on the stiff arms
    best: dict[tuple[str, str], float] = {}
    result: dict[tuple[str, str], tuple[np.ndarray, str]] = {}
    for _ in range(a.repeats):
        for c in cases:
            for label, fn in runs[c.name]:
                cpu, q, sub = fn()
                key = (c.name, label)
                best[key] = min(best.get(key, np.inf), cpu)
                result[key] = (q, sub)
    for c in cases:
        first = f"cdm_arm {a.cdm.split(',')[0]}"
        base = best[(c.name, first)]
        print(f"\n## {c.name}, {type(c.inp['controller']).__name__}, {c.K * c.inp['dt']:g} s, "
              f"{c.n} joints; max |q − q_tight| [rad]"
              f" (t1 = {c.t_move:g} s)")
        print(f"{'run':<24} {'sub/ms':>6} {'µs/period':>9} {'x real':>7} {'x cdm':>6} "
              f"{'at t1':>8} {'max move':>8} {'at end':>8} {'RMS':>8}")
        errs = {}
        for label, _ in runs[c.name]:
            q, sub = result[(c.name, label)]
            cpu = best[(c.name, label)]
            errs[label] = e = c.errors(q)
            bad = not np.all(np.isfinite(q)) or e[1] > 1e-2
            print(f"{label:<24} {sub:>6} {cpu / c.K * 1e6:>9.2f} "
                  f"{c.K * c.inp['dt'] / cpu:>7.1f} {cpu / base:>6.2f} "
                  + (" diverged (MuJoCo reset it)" if bad else
                     " ".join(f"{v:>8.1e}" for v in e)), flush=True)
        # Matched accuracy: the cheapest MuJoCo run at least as accurate over the move.
        for label, _ in runs[c.name]:
            if not label.startswith("cdm_arm"):
                continue
            ok = [(best[(c.name, m)], m) for m, _ in runs[c.name]
                  if m.startswith("MuJoCo") and errs[m][1] <= errs[label][1]]
            if ok:
                cpu, m = min(ok)
                print(f"  {label}: cheapest MuJoCo run as accurate over the move: {m}, "
                      f"MuJoCo / cdm_arm time {cpu / best[(c.name, label)]:.2f}")
            else:
                print(f"  {label}: no MuJoCo run here is as accurate over the move")
    if a.open_loop:
        open_loop("ur5", a.cdm.split(","), [k for k in _ints(a.rk4) if k <= 4], a.repeats)
    mm.set_passive_callback(None)
    mujoco.set_mju_user_warning(None)
    if warned:
        print(f"\n# MuJoCo warned {len(warned)} times (unstable runs, reset by MuJoCo), e.g. "
              f"{warned[0].strip()!r}")
    print(f"\n# load at the end {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
