"""The robust law's critical k1 on the corners of a sweep's box (issue 20): for each corner of
the payload, link-mass, cable-stiffness and cable-damping ranges of SWEEP's ``[sample]``
table, the arm is built as a variation of the sweep's scenario and
:func:`cdm_arm.control.tuning.k1_ceiling` gives the largest k1 at which the linearised law is
stable (at the scenario's M̄ and estimator, the sweep's ``[tde]`` applied). Prints every
corner, worst last, and the nominal arm's value.

    .venv/bin/python benchmarks/k1_crit_corners.py [SWEEP]

(SWEEP default: benchmarks/robustness_2dof.toml.)

A ceiling derived over such a box (k1_max = worst corner / K1_MARGIN) is one way to design the
adaptive gain for a stated uncertainty set; docs/fair_comparison.md measures what it costs.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import warnings
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cdm_arm.control.tuning import K1_MARGIN, k1_ceiling  # noqa: E402
from cdm_arm.runs.sweep import load_sweep  # noqa: E402
from cdm_arm.runs.variation import _variant_arm  # noqa: E402

KEYS = ("payload", "mass_scale", "stiffness_scale", "damping_scale")
NOMINAL = {"payload": 0.0, "mass_scale": 1.0, "stiffness_scale": 1.0, "damping_scale": 1.0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep", nargs="?", default=str(ROOT / "benchmarks" / "robustness_2dof.toml"))
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")  # the scenario's notes on gains: not what is measured here
    sweep = load_sweep(args.sweep)
    sc = sweep.scenario
    controller = "astmftsm_robust"
    first = sweep.variations(controller)[0]
    gains = dict(sc.tuning(controller).gains)
    if first.tde_delay_steps:
        gains["tde_delay_steps"] = int(first.tde_delay_steps)

    def crit(values: dict[str, float]) -> float:
        return k1_ceiling(sc.run_model(_variant_arm(sc, replace(first, **values))), gains,
                          rtol=0.02)

    ranges = []
    for key in KEYS:
        spec = sweep.sample.get(key, {"uniform": [NOMINAL[key], NOMINAL[key]]})
        if "uniform" not in spec:
            raise SystemExit(f"{args.sweep}: [sample].{key} is not a uniform range: {spec}")
        ranges.append(sorted(set(spec["uniform"])))
    print(f"{args.sweep}: {controller} at M_bar {gains['M_bar']}, TDE "
          f"{'averaged' if gains.get('tde_averaged') else 'plain'}, L = "
          f"{gains.get('tde_delay_steps', 1)}")
    print(f"nominal arm: k1_crit {crit(NOMINAL):.3g}")
    rows = []
    for corner in itertools.product(*ranges):
        values = dict(zip(KEYS, corner, strict=True))
        rows.append((crit(values), values))
    rows.sort(key=lambda r: -r[0])
    for value, values in rows:
        print("  " + ", ".join(f"{k} {v:g}" for k, v in values.items()) + f": k1_crit {value:.3g}")
    worst = rows[-1][0]
    print(f"worst corner: k1_crit {worst:.3g}, k1_max = k1_crit / K1_MARGIN ({K1_MARGIN:g}) = "
          f"{worst / K1_MARGIN:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
