"""Ablation of astmftsm_robust on the robustness sweep: each fix switched off in turn, and the
averaged TDE given to the other controllers, on the same 500 variations as
``benchmarks/robustness_2dof.toml`` (issue 11).

    .venv/bin/python benchmarks/robust_ablation.py [--runs 500] [--only NAME ...]
    .venv/bin/python benchmarks/robust_ablation.py --paper

Prints one line per case: envelope kept, and kept by TDE delay and noise level. ``--paper``:
instead, the switches on the paper case and its saturation variant (Table 2 gains): RMS error,
peak error and torque variation per joint.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cdm_arm.runs.batch import simulate_batch, stop_pool, worker_pool  # noqa: E402
from cdm_arm.runs.sweep import load_sweep  # noqa: E402

#: name -> (controller, gain overrides)
CASES = {
    "astmftsm_robust (all fixes)": ("astmftsm_robust", {}),
    "  without the k1 ceiling": ("astmftsm_robust", {"k1_max": math.inf}),
    "  with the plain TDE": ("astmftsm_robust", {"tde_averaged": False}),
    "  with explicit super-twisting": ("astmftsm_robust", {"implicit": False}),
    "  with the fully implicit step": ("astmftsm_robust", {"implicit_integral": True}),
    "astmftsm + averaged TDE": ("astmftsm", {"tde_averaged": True}),
    "nftsm + averaged TDE": ("nftsm", {"tde_averaged": True}),
    "tdc + averaged TDE": ("tdc", {"tde_averaged": True}),
}


PAPER_CASES = {
    "paper_2dof.toml": [{}, {"implicit": False}, {"implicit_integral": True},
                        {"tde_averaged": True}, {"implicit": False, "tde_averaged": True}],
    "paper_2dof_saturation.toml": [{}, {"conditioned": True}],
}


def paper() -> None:
    from cdm_arm.experiment.scenario import load_scenario, run_scenario

    for name, cases in PAPER_CASES.items():
        sc = load_scenario(ROOT / "benchmarks" / name)
        table = sc.data["controllers"]["astmftsm_robust"]
        for gains in cases:
            sc.data["controllers"]["astmftsm_robust"] = {**table, **gains}
            m = run_scenario(sc, "astmftsm_robust", progress=False).metrics()
            sc.data["controllers"]["astmftsm_robust"] = table
            f = lambda xs: " / ".join(f"{x:.3g}" for x in xs)  # noqa: E731
            keep = "kept" if m["envelope_violation"] is None else "LEFT"
            print(f"{name:28s} {str(gains or 'defaults'):45s} {keep}  RMS {f(m['rms_error'])}"
                  f"  max {f(m['max_abs_error'])}  variation {f(m['torque_variation'])}",
                  flush=True)


def kept(r: dict) -> bool:
    return r.get("envelope_violation") is None and not r.get("diverged") \
        and bool(r.get("reached_end"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=None)
    ap.add_argument("--only", nargs="+", default=None)
    ap.add_argument("--paper", action="store_true")
    args = ap.parse_args(argv)
    if args.paper:
        paper()
        return 0
    sweep = load_sweep(ROOT / "benchmarks" / "robustness_2dof.toml")
    pool = worker_pool()
    try:
        for name, (ctrl, gains) in CASES.items():
            if args.only and name.strip() not in args.only:
                continue
            t0 = time.time()
            base = sweep.variations(ctrl)[: args.runs]
            vs = [dataclasses.replace(v, gains={**v.gains, **gains}) for v in base]
            rows = simulate_batch(sweep.scenario, ctrl, vs, executor=pool, chunk_size=50)
            ok = np.array([kept(r) for r in rows])
            delay = np.array([v.tde_delay_steps for v in vs])
            noise = np.array([v.noise_std for v in vs])
            by_delay = ", ".join(f"L={d}: {100 * ok[delay == d].mean():.1f} %"
                                 for d in np.unique(delay))
            by_noise = ", ".join(f"{s:g}: {100 * ok[noise == s].mean():.0f} %"
                                 for s in np.unique(noise))
            print(f"{name:32s} kept {100 * ok.mean():5.1f} % of {len(vs)}  ({by_delay}; "
                  f"noise {by_noise})  [{time.time() - t0:.0f} s]", flush=True)
    finally:
        stop_pool(pool)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
