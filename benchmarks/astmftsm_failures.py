"""Why the paper's AST-MFTSM leaves the envelope in the robustness sweep at the paper's
one-sample TDE delay (issue 11): per failing run, k1's peak, when the torque first passes
50 N·m, the critical k1 of the sampled linearised loop of that arm (``k1_ceiling``, plain and
averaged TDE), and whether the run keeps the envelope with k1 frozen at k1(0) = 10.

    .venv/bin/python benchmarks/astmftsm_failures.py out/robustness_2dof [--count 15]

Needs the ``runs.jsonl`` of ``cdm-arm sweep benchmarks/robustness_2dof.toml``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cdm_arm.control.tuning import RunModel, k1_ceiling  # noqa: E402
from cdm_arm.engine import simulate_fast  # noqa: E402
from cdm_arm.runs.sweep import load_sweep  # noqa: E402
from cdm_arm.runs.variation import variation_inputs  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--count", type=int, default=15)
    args = ap.parse_args(argv)
    sweep = load_sweep(ROOT / "benchmarks" / "robustness_2dof.toml")
    rows = [json.loads(x) for x in (args.folder / "runs.jsonl").read_text().splitlines() if x]
    rows = [r for r in rows if r["controller"] == "astmftsm"]
    vs = sweep.variations("astmftsm")
    fail = [i for i, r in enumerate(rows)
            if r["envelope_violation"] is not None and vs[i].tde_delay_steps == 1]
    print(f"{len(fail)} of {sum(v.tde_delay_steps == 1 for v in vs)} L = 1 runs left the "
          f"envelope; the first {min(args.count, len(fail))}:\n")
    print("| run | noise [rad] | d_s scale | left at [s] | k1 peak | abs tau > 50 N·m from [s] "
          "| critical k1 plain / averaged | kept with k1 = 10 |")
    print("|---|---|---|---|---|---|---|---|")
    kept = 0
    for i in fail[: args.count]:
        v = vs[i]
        inp = variation_inputs(sweep.scenario, "astmftsm", v)
        r = simulate_fast(**inp, progress=False)
        big = np.where(np.abs(r.tau_m).max(axis=1) > 50.0)[0]
        run = RunModel.of(inp["arm"], inp["reference"], inp["envelope"], inp["duration"],
                          inp["dt"], poses=3)
        crit = (k1_ceiling(run, {}, rtol=0.02),
                k1_ceiling(run, {"tde_averaged": True}, rtol=0.02))
        frozen = dataclasses.replace(v, gains={"k1_rate": 0.0})
        r2 = simulate_fast(**variation_inputs(sweep.scenario, "astmftsm", frozen),
                           progress=False)
        ok = r2.violation is None and r2.reached_end and not r2.diverged
        kept += ok
        t_big = f"{r.t[big[0]]:.3f}" if big.size else "-"
        print(f"| {i} | {v.noise_std:g} | {v.damping_scale:.2f} | {r.violation.t:.3f} | "
              f"{r.k1.max():.1f} | {t_big} | {crit[0]:.1f} / {crit[1]:.1f} | "
              f"{'yes' if ok else 'no'} |", flush=True)
    print(f"\nkept with k1 frozen at 10: {kept} of {min(args.count, len(fail))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
