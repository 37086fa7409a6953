"""The robust law's adaptive gain under a disturbance that steps up then down (issue 20): the
paper case (benchmarks/paper_2dof.toml, or the file given) with its cosine replaced by
``--high`` N·m on every joint from ``--up`` to ``--down`` s; prints k1(0), its peak, its value
just before each step and at the end, and the derived ceiling k1_max.

    .venv/bin/python benchmarks/k1_step.py [SCENARIO] [--high 20] [--up 1] [--down 2] [--duration 4]
        [--averaged]

``--averaged`` gives every controller the averaged TDE (a ``[tde]`` table): with the paper's
plain one the derived ceiling is barely above k1(0) (10.6 on this 4 s cut; on the 20 s paper
case 37 / K1_MARGIN < 10, so it is k1(0) itself and k1 cannot rise).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cdm_arm.engine import simulate_fast  # noqa: E402
from cdm_arm.experiment.scenario import load_scenario, scenario_from_mapping  # noqa: E402


class Steps:
    """τ_d = ``high`` N·m on every joint for ``up`` <= t < ``down`` [s], else 0."""

    def __init__(self, n: int, high: float, up: float, down: float) -> None:
        self.n, self.high, self.up, self.down = n, high, up, down

    def __call__(self, t: float) -> np.ndarray:
        return np.full(self.n, self.high if self.up <= t < self.down else 0.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default=str(ROOT / "benchmarks" / "paper_2dof.toml"))
    ap.add_argument("--high", type=float, default=20.0)
    ap.add_argument("--up", type=float, default=1.0)
    ap.add_argument("--down", type=float, default=2.0)
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--controller", default="astmftsm_robust")
    ap.add_argument("--averaged", action="store_true", help="the averaged TDE for all")
    args = ap.parse_args(argv)
    base = load_scenario(args.scenario)
    data = {**base.data, "arm": base.arm, "duration": args.duration}
    if args.averaged:
        data["tde"] = {**data.get("tde", {}), "averaged": True}
    sc = scenario_from_mapping(data)
    inp = sc.simulation_inputs(args.controller)
    n = inp["arm"].n_joints
    r = simulate_fast(**{**inp, "disturbance": Steps(n, args.high, args.up, args.down)},
                      progress=False)
    k1 = r.k1[:, 0]

    def at(t: float) -> float:
        return float(k1[min(np.searchsorted(r.t, t), len(k1) - 1)])

    print(f"{args.controller} on {base.name}, step {args.high:g} N·m from {args.up:g} to "
          f"{args.down:g} s: k1(0) = {k1[0]:.6g}, before the step up {at(args.up - 1e-3):.6g}, "
          f"peak {k1.max():.6g} at t = {r.t[int(np.argmax(k1))]:.3f} s, before the step down "
          f"{at(args.down - 1e-3):.6g}, end {k1[-1]:.6g}; k1_max = "
          f"{inp['controller'].gains.k1_max}; envelope {'kept' if r.completed else 'LEFT'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
