"""Routed cable arms (issue 26) with all four controllers: the paper's 2-DOF case on the
series-elastic arm (today's per-joint transmission, fused engine), on its 2n antagonistic
rebuild and on its n+1 rebuild, and the 3-joint n+1 arm of ``benchmarks/cables_3dof_n1.toml``;
each at the scenario's disturbance, at 20 N·m cos 5t on every joint (within the tension
bounds of the 2n arm, beyond those of the n+1 arms) and at 40 N·m cos 5t (beyond all); and
the UR5 of ``benchmarks/ur5_envelope.toml`` per joint and with a wrist cable differential
(``benchmarks/ur5_differential.toml``: two coupled closed cables).
Prints the markdown table of docs/cables.md. Routed arms run in the compiled cable loop
(``--engine reference``: the Python loop ``simulate_cables``).
Run: `.venv/bin/python benchmarks/cables.py [--duration S] [--engine fast|reference]`
(default the scenarios' 20 s, the compiled loop).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from cdm_arm.engine import simulate_fast
from cdm_arm.experiment.cables import run_cable_scenario
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.signals.disturbance import CosineDisturbance

ROOT = Path(__file__).resolve().parent.parent
CONTROLLERS = ("astmftsm", "astmftsm_robust", "nftsm", "tdc")
BENCH, URDF = ROOT / "benchmarks", ROOT / "urdf"
PAPER, ARM3 = BENCH / "paper_2dof.toml", BENCH / "cables_3dof_n1.toml"
LOADS = (20.0, 40.0)  # [N·m] the heavy disturbances, A cos 5t on every joint
CASES = (  # (arm label, scenario, routing file (None: the arm's own; "per-joint"), loads)
    ("2-DOF series-elastic", PAPER, "per-joint", LOADS),
    ("2-DOF 2n", PAPER, URDF / "cable_arm_2dof_2n.cables.toml", LOADS),
    ("2-DOF n+1", PAPER, URDF / "cable_arm_2dof_n1.cables.toml", LOADS),
    ("3-DOF n+1", ARM3, None, LOADS),
    ("UR5 per-joint", BENCH / "ur5_envelope.toml", "per-joint", ()),
    ("UR5 wrist differential", BENCH / "ur5_differential.toml", None, ()),
)


def row(label: str, dist: str, ctrl: str, metrics: dict, cables: dict | None,
        wall: float) -> str:
    kept = metrics["envelope_violation"] is None and metrics["diverged"] is None
    where = "" if kept else (f" (left at {metrics['envelope_violation']['t']:.3g} s)"
                             if metrics["envelope_violation"] else " (diverged)")
    emax = max(metrics["max_abs_error"])
    if cables is None:
        tail = "– | – | – | –"
    else:
        slack = (f"yes, {max(cables['slack_time_s']):.3g} s" if cables["any_slack"] else "no")
        tail = (f"{min(cables['min_tension_N']):.3g} | {max(cables['peak_over_max']):.3g} | "
                f"{slack} | {cables['saturated_time_s']:.3g}")
    return (f"| {label} | {dist} | {ctrl} | {'yes' if kept else 'no'}{where} | {emax:.3g} | "
            f"{tail} | {wall:.0f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=None, help="simulated time [s]")
    ap.add_argument("--engine", choices=("fast", "reference"), default="fast",
                    help="the routed arms' loop (default: compiled)")
    args = ap.parse_args()
    print("| arm | disturbance | controller | envelope kept | max abs e [rad] | min tension "
          "[N] | peak / bound | any slack (longest cable) | saturated [s] | wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for label, scen_path, routing, loads in CASES:
        sc = load_scenario(scen_path)
        n = sc.build_arm().n_joints
        duration = sc.duration if args.duration is None else args.duration
        for dist_label, dist in [("scenario", None)] + [
                (f"{a:g} cos 5t", CosineDisturbance(a, 5.0, n)) for a in loads]:
            for ctrl in CONTROLLERS:
                t0 = time.perf_counter()
                if routing == "per-joint":
                    inputs = {**sc.simulation_inputs(ctrl), "duration": duration}
                    if dist is not None:
                        inputs["disturbance"] = dist
                    res = simulate_fast(**inputs, progress=False)
                    print(row(label, dist_label, ctrl, res.metrics(), None,
                              time.perf_counter() - t0), flush=True)
                    continue
                m = run_cable_scenario(sc, ctrl, routing, duration, dist,
                                       engine=args.engine).metrics()
                print(row(label, dist_label, ctrl, m, m["cables"], time.perf_counter() - t0),
                      flush=True)


if __name__ == "__main__":
    main()
