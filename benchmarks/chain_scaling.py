"""Per-period cost against the number of joints: generated serial chains of n revolute joints
(2 .. 30), the default cable transmission, the default integrator (error-controlled ROS34PW2).

Rows per n: CPU µs per 1 ms period of the plant alone (``FlexiblePlant.rollout``, open loop:
holding torque plus a small chirp) and of the closed loop on the fused engine (``tdc``, the
issue-10 scenario of benchmarks/any_arm.py generated for the chain: a 0.3 rad quintic per
joint, automatic gains), with the accepted and rejected sub-steps; then the exponent p of
cost ∝ n^p fitted (least squares in log-log) over the rows.

    .venv/bin/python benchmarks/chain_scaling.py [--sizes 2,6,12,20,30] [--duration 1.0]

CPU time of this process (``time.process_time``), the best of ``--repeats``: on a shared
machine compare the rows of one run.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from cdm_arm import DefaultTransmissionWarning, FlexiblePlant, load_arm
from cdm_arm.engine import simulate_fast
from cdm_arm.experiment.scenario import scenario_from_mapping

sys.path.insert(0, str(Path(__file__).resolve().parent))
from any_arm import any_arm_scenario  # noqa: E402


def chain_urdf(n: int) -> str:
    """A serial chain of n revolute joints, axes alternating z / y, links 0.25·0.93^i m long
    of 2·0.9^i kg (box inertias): an arm that tapers like real ones."""
    parts = ['<?xml version="1.0"?>', f'<robot name="chain{n}">', '  <link name="link0"/>']
    offset = 0.1
    for i in range(1, n + 1):
        length, mass, width = 0.25 * 0.93**i, 2.0 * 0.9**i, 0.05
        ixx = mass * (width**2 + length**2) / 12
        izz = mass * 2 * width**2 / 12
        axis = "0 0 1" if i % 2 else "0 1 0"
        parts += [
            f'  <joint name="j{i}" type="revolute"><parent link="link{i - 1}"/>'
            f'<child link="link{i}"/><origin xyz="0 0 {offset:.6g}"/><axis xyz="{axis}"/>'
            '<limit lower="-3" upper="3" effort="100" velocity="10"/></joint>',
            f'  <link name="link{i}"><inertial><origin xyz="0 0 {length / 2:.6g}"/>'
            f'<mass value="{mass:.6g}"/><inertia ixx="{ixx:.6g}" ixy="0" ixz="0" '
            f'iyy="{ixx:.6g}" iyz="0" izz="{izz:.6g}"/></inertial></link>',
        ]
        offset = length
    parts.append("</robot>")
    return "\n".join(parts)


def best_cpu(fn, repeats: int):
    """(best CPU seconds over ``repeats`` calls, the last result)."""
    best, out = np.inf, None
    for _ in range(repeats):
        c0 = time.process_time()
        out = fn()
        best = min(best, time.process_time() - c0)
    return best, out


def measure(n: int, folder: Path, duration: float, repeats: int) -> dict[str, float]:
    path = folder / f"chain{n}.urdf"
    path.write_text(chain_urdf(n))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultTransmissionWarning)
        arm = load_arm(path)
        sc = scenario_from_mapping(any_arm_scenario(str(path), duration))
        inp = {**sc.simulation_inputs("tdc"), "progress": False}
    plant = FlexiblePlant(arm)
    q0 = np.zeros(n)
    start = plant.equilibrium_state(q0)
    K = int(round(duration / 1e-3))
    t = np.arange(K)[:, None] * 1e-3
    taus = plant.holding_torque(q0) + 0.05 * np.sin(20.0 * t * t + np.arange(n))
    tds = np.zeros_like(taus)
    plant.rollout(start, taus[:5], 1e-3, tds[:5])  # compile / load
    cpu_plant, roll = best_cpu(lambda: plant.rollout(start, taus, 1e-3, tds), repeats)
    simulate_fast(**{**inp, "duration": 0.01})
    cpu_loop, res = best_cpu(lambda: simulate_fast(**inp), repeats)
    integ = res.meta["integrator"]
    periods = len(res.t) - 1
    return {"n": n, "plant_us": cpu_plant / K * 1e6, "plant_sub": roll.substeps / K,
            "plant_rej": roll.rejected, "loop_us": cpu_loop / periods * 1e6,
            "loop_sub": integ["substeps_total"] / periods, "loop_rej": integ["rejected"],
            "periods": periods}


def exponent(ns: list[int], us: list[float]) -> float:
    """p of us ∝ n^p, least squares in log-log."""
    return float(np.polyfit(np.log(ns), np.log(us), 1)[0])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="2,6,12,20,30")
    ap.add_argument("--duration", type=float, default=1.0, help="simulated seconds per run")
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args(argv)
    sizes = [int(v) for v in a.sizes.split(",")]
    print(f"# chain_scaling {datetime.datetime.now():%Y-%m-%d %H:%M}, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}")
    print(f"{'n':>3} {'plant us/period':>16} {'sub/period':>10} {'rej':>4} "
          f"{'closed loop us/period':>22} {'sub/period':>10} {'rej':>4}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            r = measure(n, Path(tmp), a.duration, a.repeats)
            rows.append(r)
            print(f"{n:>3} {r['plant_us']:>16.1f} {r['plant_sub']:>10.2f} {r['plant_rej']:>4} "
                  f"{r['loop_us']:>22.1f} {r['loop_sub']:>10.2f} {r['loop_rej']:>4}", flush=True)
    if len(rows) > 1:
        ns = [r["n"] for r in rows]
        fit = [exponent(ns, [r[k] for r in rows]) for k in ("plant_us", "loop_us")]
        per = [exponent(ns, [r[k] / r[s] for r in rows])
               for k, s in (("plant_us", "plant_sub"), ("loop_us", "loop_sub"))]
        print(f"fitted exponent p (cost ∝ n^p), plant: {fit[0]:.2f}, closed loop: "
              f"{fit[1]:.2f}; per sub-step: {per[0]:.2f} / {per[1]:.2f}")
    print(f"# load at the end {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
