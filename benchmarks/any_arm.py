"""Any arm with no gains: per arm and controller, the automatic M̄ (range over joints), whether
the envelope was kept, the RMS error and the wall time (issue 10).

Each arm gets the scenario of the issue's acceptance, generated here: from the middle of every
joint's range (0 for an unbounded joint), a 0.3 rad quintic per joint (a quarter of the range
where that is shorter, as the 0.3 m lift of tests/data/vendor/five_joint_mixed.urdf) over 3 s,
held for 1 s;
envelope Ω_L = 0.05 e^(−1.5 t) + 0.005, Ω_H = 0.075 e^(−1.5 t) + 0.005 rad (0.055 / 0.08 at
t = 0, 5.6 / 5.8 mrad at the end of the move); disturbance 0.3 (J + M_ii(q0)) cos(5 t) N·m per
joint; no [controllers] gains, so every tunable gain is automatic (cdm_arm.control.tuning).

    .venv/bin/python benchmarks/any_arm.py [--arms ur10,z1,...] [--duration 4] [--engine fast]
"""

from __future__ import annotations

import argparse
import datetime
import platform
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from cdm_arm.errors import CdmArmError, SimulationDiverged
from cdm_arm.experiment.scenario import run_scenario, scenario_from_mapping
from cdm_arm.model.arm import DefaultTransmissionWarning, load_arm
from cdm_arm.model.link_inertia import InertiaOptions

ROOT = Path(__file__).resolve().parent.parent
#: example-robot-data arms (fixed base; kinova and bravo7 with continuous joints, talos_arm
#: with zero-inertia fixed links and a locked gripper, double_pendulum with [0, 0] limits) and
#: our own: the 2-DOF paper arm (its Table 1 transmission) and the 3-joint test arm with its
#: own transmission file.
ARMS = ("ur3_limited", "ur5", "ur10", "panda", "xarm7", "z1", "asr_twodof", "kinova",
        "bravo7_no_ee", "double_pendulum", "talos_arm", "so101", "finger_edu",
        str(ROOT / "urdf" / "cable_arm_2dof.urdf"), str(ROOT / "tests" / "data" / "arm3" /
                                                      "arm3.urdf"))
#: Vendor-style files of issue 23 (tests/data/vendor): an undeclared XML prefix, a 0.7 %
#: triangle violation (repaired by default), a gripper with a driven leader, a kinematic-only
#: arm (inertia from geometry, asked for in its scenario's [inertia] table), an arm upright at
#: its neutral pose that folds during the move, and a 5-joint arm with a prismatic, a
#: continuous and a skewed joint and a zero-inertia sensor link. ``--vendor`` runs them.
VENDOR = tuple(str(ROOT / "tests" / "data" / "vendor" / f) for f in (
    "gen3_robotiq.urdf", "ur5e_drake.urdf", "xarm6_triangle.urdf", "xarm6_with_gripper.urdf",
    "al5d_kinematic.urdf", "five_joint_mixed.urdf"))
#: The [inertia] table of the scenario of an arm that needs one (by file name).
INERTIA = {"al5d_kinematic.urdf": {"from_geometry": True}}
CONTROLLERS = ("astmftsm", "astmftsm_robust", "nftsm", "tdc")


def any_arm_scenario(arm_source: str, duration: float = 4.0, move: float = 0.3,
                     t1: float = 3.0, decay: float = 1.5) -> dict[str, Any]:
    """The acceptance scenario of issue 10 for ``arm_source`` (a mapping for
    :func:`cdm_arm.experiment.scenario.scenario_from_mapping`); ``decay`` [1/s] of the envelope."""
    inertia = INERTIA.get(Path(arm_source).name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultTransmissionWarning)
        arm = load_arm(arm_source, inertia=InertiaOptions(**inertia) if inertia else None)
    lo, hi = arm.lower_limits, arm.upper_limits
    finite = np.isfinite(lo) & np.isfinite(hi) & (hi - lo < 1e3)
    q0 = np.where(finite, 0.5 * (np.where(finite, lo, 0.0) + np.where(finite, hi, 0.0)), 0.0)
    # a joint whose range is short (a 0.3 m lift) moves a quarter of it, not past its limit
    move = np.where(finite, np.minimum(move, 0.25 * np.where(finite, hi - lo, np.inf)), move)
    total = arm.transmission.motor_inertia + np.diag(arm.mass_matrix(q0))
    return {
        "name": f"any_arm_{arm.name}",
        "description": f"{arm.name}: {np.max(move):g} rad quintic per joint (a quarter of "
                       f"a shorter range) from mid-range over {t1} s, no gains",
        "arm": arm_source, "duration": duration, "control_period": 1e-3,
        "trajectory": {"t0": 0.0, "t1": t1, "q0": q0.tolist(), "q1": (q0 + move).tolist()},
        "envelope": {"low": {"kind": "exponential", "a": 0.05, "b": decay, "c": 0.005},
                     "high": {"kind": "exponential", "a": 0.075, "b": decay, "c": 0.005}},
        "disturbance": {"kind": "cosine", "amplitude": (0.3 * total).tolist(), "omega": 5.0},
        **({"inertia": inertia} if inertia else {}),
    }


def run_arm(arm_source: str, duration: float, engine: str) -> list[dict[str, Any]]:
    """One row per controller: chosen M̄ range, envelope kept, worst-joint RMS error, wall."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultTransmissionWarning)
        sc = scenario_from_mapping(any_arm_scenario(arm_source, duration))
        arm = sc.build_arm()
    rows = []
    for name in CONTROLLERS:
        t0 = time.perf_counter()
        tuning = sc.tuning(name)
        t_tune = time.perf_counter() - t0
        Mb = np.asarray(tuning.gains["M_bar"], dtype=float)
        row = {"arm": arm.name, "n": arm.n_joints, "controller": name,
               "M_bar": (float(Mb.min()), float(Mb.max())),
               "other": {k: tuning.gains[k] for k in tuning.auto if k != "M_bar"},
               "radius": tuning.coupled_radius, "tune_s": t_tune,
               "stable": sc.gain_report(name).stable}
        try:
            res = run_scenario(sc, name, progress=False, engine=engine)
            m = res.metrics()
            row.update(kept=m["envelope_violation"] is None,
                       violation=m["envelope_violation"], rms=max(m["rms_error"]),
                       margin=min(x for x in m["envelope_min_margin"] if x is not None),
                       wall=m["wall_time_s"])
        except SimulationDiverged as exc:
            row.update(kept=False, violation=str(exc), rms=float("nan"), margin=float("nan"),
                       wall=float("nan"))
        rows.append(row)
    return rows


def _span(value: Any) -> str:
    """A gain for the table: its value, or min..max over the joints."""
    v = np.atleast_1d(np.asarray(value, dtype=float))
    return f"{v.min():.3g}" if np.ptp(v) == 0 else f"{v.min():.3g}..{v.max():.3g}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--arms", help="comma-separated robot names or URDF paths (default: all)")
    p.add_argument("--duration", type=float, default=4.0, help="simulated time [s] (4)")
    p.add_argument("--engine", default="fast", choices=("fast", "reference"))
    p.add_argument("--vendor", action="store_true",
                   help="the vendor-style files of issue 23 (tests/data/vendor) instead")
    args = p.parse_args(argv)
    arms = args.arms.split(",") if args.arms else list(VENDOR if args.vendor else ARMS)
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M")
    print(f"# any_arm  {now} UTC  {platform.machine()}  python {platform.python_version()}  "
          f"duration {args.duration} s  engine {args.engine}")
    print("| arm | joints | controller | auto M̄ [kg·m²] (min..max) | other auto gains | "
          "coupled radius | envelope kept | min margin [rad] | RMS e, worst joint [rad] | "
          "tuning [s] | run wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    worst = 0
    for source in arms:
        try:
            rows = run_arm(source, args.duration, args.engine)
        except CdmArmError as exc:
            print(f"| {Path(source).stem} | - | - | does not load: {str(exc)[:80]} | | | | | | | |")
            continue
        for r in rows:
            other = ", ".join(f"{k} {_span(v)}" for k, v in r["other"].items())
            kept = "yes" if r["kept"] else f"**no** ({r['violation']})"
            worst = max(worst, 0 if r["kept"] else 1)
            warned = "" if r["stable"] else " (warned)"
            print(f"| {r['arm']} | {r['n']} | {r['controller']} | {r['M_bar'][0]:.3g}.."
                  f"{r['M_bar'][1]:.3g} | {other} | {r['radius']:.4f}{warned} | {kept} | "
                  f"{r['margin']:.3g} | {r['rms']:.3g} | {r['tune_s']:.2f} | "
                  f"{r['wall']:.2f} |", flush=True)
    return worst


if __name__ == "__main__":
    raise SystemExit(main())
