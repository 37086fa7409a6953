"""Speed of a single run and of batches (issue 5, part 5). Prints a table.

Run: `.venv/bin/python benchmarks/speed.py [--batch-duration 1.0] [--skip-batch] [--sizes 1,200]`.
Rows, all measured in this run (shared machine: compare rows of one run):

* single run, per arm and controller: wall time and real-time factor (RTF) of
  `cdm_arm.engine.simulate_fast` (whole call, incl. checks and sampling) and of the reference
  `cdm_arm.simulate` (2-DOF only for the slow loop; UR5/Panda on a shorter run);
* your own controller from Python: a NumPy PD + TDE law in a Python loop over
  `FlexiblePlant.step` (the compiled plant, and backend="numpy"), next to the fused engine's
  TDC on the same 20 s paper case (issue 13, item 5);
* per-call times: `FlexiblePlant.step` compiled and NumPy, `FlexiblePlant.rollout` per period,
  one controller `compute`, and the fused engine's time per control step;
* the plain reference point: `plant_reference.sub_stepped_rk4` of the same plant, with the
  sub-steps an explicit method needs to be stable (20 per ms on the paper's arm);
* the floor: the Pinocchio calls of one Rosenbrock step alone through cdm_arm.plant.native, in a
  compiled loop, and the real-time factors they allow at best, single and on every core:
  the default (ROS34PW2 reusing the link derivatives: 1 ``aba`` + ``computeMinverse``, 3
  ``aba``), the same with the exact Jacobian (1 ``computeABADerivatives`` + 3 ``aba``) and
  the first version's RODAS4 (1 + 5);
* batch aggregate RTF = simulated time actually run (runs that leave the envelope stop
  there) / wall, on a process pool over every core, the paper case (20 s per run): B copies
  of it, variations sampled like benchmarks/robustness_2dof.toml (and the same without encoder
  noise and TDE delay), for the default integrator and others, with the sub-steps they took
  per period.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from cdm_arm import DefaultTransmissionWarning
from cdm_arm.control.base import Observation
from cdm_arm.engine import simulate_fast, warmup
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.plant.flexible import FlexiblePlant
from cdm_arm.plant.reference_solution import sub_stepped_rk4
from cdm_arm.runs.batch import simulate_batch
from cdm_arm.runs.sweep import load_sweep
from cdm_arm.runs.variation import Variation
from cdm_arm.simulation.closed_loop import simulate

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "benchmarks" / "paper_2dof.toml"
PANDA = ROOT / "benchmarks" / "panda_envelope.toml"
UR5 = ROOT / "benchmarks" / "ur5_envelope.toml"


def _inputs(sc, name):
    return {**sc.simulation_inputs(name), "progress": False}


def _best(fn, repeats=3):
    """Best wall time of ``repeats`` calls (a diverging run counts up to its divergence)."""
    from cdm_arm.errors import SimulationDiverged

    times, cpus = [], []
    out = None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            out = fn()
        except SimulationDiverged as exc:
            out = exc.partial_result
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    _best.cpu = min(cpus)  # CPU time of the best repeat's kind, read by single_runs
    return min(times), out


def per_call(sc, name, steps=2000):
    """µs per FlexiblePlant.step and per controller.compute (the reference path)."""
    inp = _inputs(sc, name)
    arm, ctrl, ref, env = inp["arm"], inp["controller"], inp["reference"], inp["envelope"]
    plant = FlexiblePlant(arm)
    q0 = ref(0.0).q
    s = plant.equilibrium_state(q0)
    tau = plant.holding_torque(q0) + 0.01
    t0 = time.perf_counter()
    for _ in range(steps):
        s = plant.step(s, tau, 1e-3)
    step_us = (time.perf_counter() - t0) / steps * 1e6
    ctrl.reset(q0, plant.holding_torque(q0))
    obs = [Observation(k * 1e-3, q0, np.zeros(arm.n_joints), ref(k * 1e-3), env(k * 1e-3))
           for k in range(steps)]
    t0 = time.perf_counter()
    for o in obs:
        ctrl.compute(o)
    ctrl_us = (time.perf_counter() - t0) / steps * 1e6
    return step_us, ctrl_us, plant, tau


class NumpyPdTde:
    """A user's own controller in plain NumPy (not compiled): PD + time-delay estimation,
    τ = M̄ (q̈_d + K_d ė + K_p e) + τ_prev − M̄ q̈_est, with e = q_d − q."""

    def __init__(self, n: int, dt: float, M_bar=0.12, Kp=100.0, Kd=20.0) -> None:
        self.dt, self.M, self.Kp, self.Kd = dt, M_bar, Kp, Kd
        self.tau_prev = np.zeros(n)
        self.dq_prev = np.zeros(n)

    def reset(self, tau0: np.ndarray) -> None:
        self.tau_prev = np.array(tau0, dtype=float)

    def compute(self, q, dq, ref) -> np.ndarray:
        ddq_est = (dq - self.dq_prev) / self.dt
        self.dq_prev = dq
        tau = (self.M * (ref.ddq + self.Kd * (ref.dq - dq) + self.Kp * (ref.q - q))
               + self.tau_prev - self.M * ddq_est)
        self.tau_prev = tau
        return tau


def user_loop(sc, backend: str) -> tuple[float, float]:
    """A Python loop over the paper case with NumpyPdTde and ``FlexiblePlant.step``
    (``backend``): (wall [s], max |e| [rad])."""
    inp = _inputs(sc, "tdc")
    arm, ref, dist = inp["arm"], inp["reference"], inp["disturbance"]
    plant = FlexiblePlant(arm, backend=backend)
    dt, K = sc.control_period, sc.steps()
    q0 = ref(0.0).q
    s = plant.equilibrium_state(q0)
    ctrl = NumpyPdTde(arm.n_joints, dt)
    ctrl.reset(plant.holding_torque(q0))
    plant.step(s, plant.holding_torque(q0), dt)  # compile / load the kernels
    err = 0.0
    t0 = time.perf_counter()
    for k in range(K):
        r = ref(k * dt)
        err = max(err, float(np.abs(s.q - r.q).max()))
        s = plant.step(s, ctrl.compute(s.q, s.dq, r), dt, dist(k * dt))
    return time.perf_counter() - t0, err


def pinocchio_floor(arm, first="derivatives", n_aba=5, reps=20000):
    """µs per step of the Pinocchio calls alone (the fused engine's per-step floor): the
    first call (``"derivatives"``: computeABADerivatives; ``"aba_minv"``: aba +
    computeMinverse, the link derivatives reused) and ``n_aba`` aba."""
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
    def loop(fa, fd, m, d, q, v, t, o, reps):
        for _ in range(reps):
            _c_call6(fd, m, d, q, v, t, o)
            for _ in range(n_aba):
                _c_call6(fa, m, d, q, v, t, o)

    head = lib.derivatives_address if first == "derivatives" else lib.aba_minv_address
    args = (lib.aba_address, head, nm.handle, d, q.ctypes.data,
            v.ctypes.data, tau.ctypes.data, out.ctypes.data)
    loop(*args, 10)
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        loop(*args, reps)
        best = min(best, (time.perf_counter() - t0) / reps * 1e6)
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch-duration", type=float, default=None,
                    help="simulated seconds per batch run (default: the paper case's 20 s)")
    ap.add_argument("--skip-batch", action="store_true")
    ap.add_argument("--sizes", default="1,200")
    ap.add_argument("--variations", default="copies,no noise,robustness",
                    help="batch variation sets to run (comma-separated): copies (B copies of the "
                    "paper case), no noise, robustness")
    ap.add_argument("--skip-single", action="store_true", help="batches only")
    ap.add_argument("--integrators-skip", default="",
                    help="integrator rows to leave out (comma-separated: default, exact "
                    "Jacobian, rodas4 ec, rodas4 x1)")
    ap.add_argument("--in-process", action="store_true",
                    help="batches in this process (no pool), timed in CPU time too: the "
                    "aggregate a dedicated core would give, times the cores (a loaded machine)")
    args = ap.parse_args()
    warnings.simplefilter("ignore", DefaultTransmissionWarning)
    warmup()
    print(f"# speed  {time.strftime('%Y-%m-%d %H:%M')}  {platform.machine()}  "
          f"{os.cpu_count()} cores  python {platform.python_version()}  "
          f"load {os.getloadavg()[0]:.2f}")
    paper = load_scenario(PAPER)
    ur5 = load_scenario(UR5)
    cases = [("cable_arm_2dof", paper, paper.duration), ("ur5", ur5, ur5.duration),
             ("panda", load_scenario(PANDA), 8.0)]
    if not args.skip_single:
        single_runs(paper, cases)
    if args.skip_batch:
        return
    batches(paper, args)


def single_runs(paper, cases) -> None:
    print("\n## single run (fast = cdm_arm.engine.simulate_fast, whole call; ref = simulate)")
    print(f"{'arm':15s} {'ctrl':9s} {'sim s':>6s} {'fast s':>8s} {'fast RTF':>9s} "
          f"{'µs/step':>8s} {'ref RTF':>8s} {'speed-up':>8s} {'CPU RTF':>8s}")
    for arm_name, sc, dur in cases:
        for name in ("astmftsm", "nftsm", "tdc"):
            wall, res = _best(lambda sc=sc, name=name: simulate_fast(**_inputs(sc, name)))
            fast_cpu = _best.cpu
            ref_sc = sc if arm_name == "cable_arm_2dof" else replace(sc, duration=1.0)
            rwall, _ = _best(lambda s=ref_sc, name=name: simulate(**_inputs(s, name)), 1)
            ref_rtf = ref_sc.duration / rwall
            dur = float(res.t[-1]) if len(res.t) else dur
            fast_rtf = dur / wall
            print(f"{arm_name:15s} {name:9s} {dur:6.1f} {wall:8.3f} {fast_rtf:8.1f}x "
                  f"{wall / (dur / 1e-3) * 1e6:8.1f} {ref_rtf:7.2f}x {fast_rtf / ref_rtf:7.1f}x"
                  f" {dur / fast_cpu:7.1f}x"
                  + ("" if res.completed else f"  (stopped at {res.t[-1]:.3g} s: "
                     + ("diverged)" if res.diverged else "envelope violated)")))
    print("\n## your own controller in a Python loop (NumPy PD + TDE, FlexiblePlant.step) next "
          "to the fused engine, paper case 20 s")
    print(f"{'path':52s} {'wall s':>7s} {'RTF':>7s} {'µs/step':>8s} {'max|e| rad':>11s}")
    rows = []
    for backend in ("compiled", "numpy"):
        wall, err = user_loop(paper, backend)
        rows.append((f"Python loop, FlexiblePlant.step backend={backend}", wall, err))
    wall, res = _best(lambda: simulate_fast(**_inputs(paper, "tdc")))
    rows.append(("fused engine, tdc (simulate_fast)", wall, float(np.abs(res.e).max())))
    for label, wall, err in rows:
        print(f"{label:52s} {wall:7.2f} {paper.duration / wall:6.1f}x "
              f"{wall / paper.steps() * 1e6:8.1f} {err:11.2e}")
    print("\n## per call and the plain sub-stepped RK4 point, 2-DOF arm")
    step_us, ctrl_us, plant, tau = per_call(paper, "astmftsm")
    numpy_plant = FlexiblePlant(plant.arm, backend="numpy")
    s0 = numpy_plant.equilibrium_state(paper.build_reference(2)(0.0).q)
    t0 = time.perf_counter()
    s = s0
    for _ in range(500):
        s = numpy_plant.step(s, tau, 1e-3)
    numpy_us = (time.perf_counter() - t0) / 500 * 1e6
    taus_r = np.tile(tau, (20000, 1))
    plant.rollout(s0, taus_r[:10], 1e-3)
    t0 = time.perf_counter()
    plant.rollout(s0, taus_r, 1e-3)
    rollout_us = (time.perf_counter() - t0) / 20000 * 1e6
    wall, res = _best(lambda: simulate_fast(**_inputs(paper, "astmftsm")))
    fused_us = wall / 20000 * 1e6
    arm = plant.arm
    x0 = plant.equilibrium_state(paper.build_reference(2)(0.0).q).x
    steps = 500
    taus = np.tile(tau, (steps, 1))
    t0 = time.perf_counter()
    sub_stepped_rk4(arm.model, arm.transmission, x0, taus, 1e-3, substeps=20)
    rk4_us = (time.perf_counter() - t0) / steps * 1e6
    desc = plant.describe()
    print(f"# integrator: {desc}")
    print(f"{'FlexiblePlant.step (compiled, from Python)':42s} {step_us:9.1f} µs")
    print(f"{'FlexiblePlant.step (backend=numpy)':42s} {numpy_us:9.1f} µs")
    print(f"{'FlexiblePlant.rollout, per period':42s} {rollout_us:9.1f} µs")
    print(f"{'AstMftsm.compute':42s} {ctrl_us:9.1f} µs")
    print(f"{'fused engine, whole control step':42s} {fused_us:9.1f} µs "
          f"({(numpy_us + ctrl_us) / fused_us:.1f}x less than numpy step + compute)")
    print(f"{'sub_stepped_rk4, 20 RK4 steps per 1 ms':42s} {rk4_us:9.1f} µs "
          f"({rk4_us / fused_us:.1f}x the fused step; plant only)")
    print("\n## floor: Pinocchio's calls of one Rosenbrock step alone")
    cores = os.cpu_count() or 1
    floors = (("ros34pw2 reuse (default)", "aba_minv", 3),
              ("ros34pw2 exact Jacobian", "derivatives", 3), ("rodas4 (first version)",
                                                              "derivatives", 5))
    for arm_name, sc, _ in cases:
        for label, first, n_aba in floors:
            floor = pinocchio_floor(sc.build_arm(), first, n_aba)
            if floor is None:
                print("native calls unavailable: no floor measured")
                break
            print(f"{arm_name:15s} {label:25s} {floor:6.2f} µs/step  -> at best "
                  f"{1e3 / floor:6.0f}x single, {cores * 1e3 / floor:6.0f}x aggregate on "
                  f"{cores} cores")


def batches(paper, args) -> None:
    duration = paper.duration if args.batch_duration is None else args.batch_duration
    where = ("in this process (one engine call)" if args.in_process
             else f"process pool of {os.cpu_count()}")
    print(f"\n## batch aggregate RTF (paper case, {duration:g} s per run, astmftsm, {where}); "
          "variations: B copies of the paper case, robustness_2dof's (payload, masses, cable, "
          "disturbance, encoder noise, TDE delay) or the same without noise and delay")
    print(f"{'B':>6s} {'variations':11s} {'integrator':17s} {'wall s':>8s} {'sim s run':>10s} "
          f"{'full runs':>9s} {'aggregate RTF':>14s} {'µs/run-step':>12s} {'sub/period':>10s} "
          f"{'rej/period':>10s}" + (f" {'CPU µs/run-step':>15s} {'CPU-time aggregate':>18s}"
                                    if args.in_process else ""))
    cores = os.cpu_count() or 1
    sweep = load_sweep(ROOT / "benchmarks" / "robustness_2dof.toml")
    quiet = replace(sweep, sample={k: v for k, v in sweep.sample.items()
                                   if k not in ("noise_std", "tde_delay_steps")})
    integrators = {"default": {}, "exact Jacobian": {"jacobian_reuse": 0},
                   "rodas4 ec": {"method": "rodas4"},
                   "rodas4 x1": {"method": "rodas4", "substeps": 1}}
    sizes = [int(s) for s in args.sizes.split(",")]
    skip = set(args.integrators_skip.split(",")) if args.integrators_skip else set()
    with ProcessPoolExecutor(max_workers=os.cpu_count()) as pool:
        simulate_batch(replace(paper, duration=duration), "astmftsm",
                       replace(sweep, runs=4).variations("astmftsm"), executor=pool,
                       progress=False)  # warm the workers
        for B in sizes:
            for vname, sw in (("copies", None), ("no noise", quiet), ("robustness", sweep)):
                if vname not in args.variations.split(","):
                    continue
                vs = ([Variation(tag=i) for i in range(B)] if sw is None
                      else replace(sw, runs=B).variations("astmftsm"))
                for iname, table in integrators.items():
                    if B == 1 and (vname != "copies" or iname != "default"):
                        continue
                    if iname in skip:
                        continue
                    data = {**paper.data, "integrator": table} if table else paper.data
                    sc_b = replace(paper, duration=duration, data=data)
                    ex = None if B == 1 or args.in_process else pool
                    t0, c0 = time.perf_counter(), time.process_time()
                    res = simulate_batch(sc_b, "astmftsm", vs, executor=ex, progress=False)
                    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                    simulated = sum(r["simulated_time_s"] for r in res)
                    full = sum(bool(r["reached_end"]) for r in res)
                    periods = sum(r["samples"] - 1 for r in res)
                    sub = sum(r["integrator"]["substeps_total"] for r in res) / periods
                    rej = sum(r["integrator"]["rejected"] for r in res) / periods
                    print(f"{B:6d} {vname:11s} {iname:17s} {wall:8.2f} {simulated:10.0f} "
                          f"{full:5d}/{B:<4d}{simulated / wall:13.0f}x "
                          f"{wall / (simulated / 1e-3) * 1e6:12.2f} {sub:10.3f} {rej:10.3f}"
                          + (f" {cpu / (simulated / 1e-3) * 1e6:15.2f} "
                             f"{cores * simulated / cpu:17.0f}x" if args.in_process else ""),
                          flush=True)


if __name__ == "__main__":
    main()
