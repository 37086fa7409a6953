"""The paper's central claim where it binds (issue 11): which controllers keep the envelope
Ω_L = Ω_H = 0.05 e^(−b t) + 0.002 rad from an initial error of 2.5 deg on both joints, for
b in {3, 5, 8, 10, 15}, with and without the barrier (``barrier = false``: η = e, γ = 1), and
TDC at its printed gains and retuned.

    .venv/bin/python benchmarks/binding_envelope.py [--b 3 5 8 10 15] [--json out.json]

Base scenario: benchmarks/binding_envelope.toml (b = 8 there); every controller label of that
file is run on the fused engine. Per run: kept or the time it left; the largest share of the
envelope the error used, max over samples and joints of e / Ω_H (e > 0) or −e / Ω_L; and γ's
peak, the barrier's ∂η/∂e (SPEC section 3) on the error inside the envelope (what the law sees:
the runs have no noise), for the controllers that use the barrier.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cdm_arm.experiment.scenario import run_scenario, scenario_from_mapping  # noqa: E402
from cdm_arm.signals.envelope import barrier_partials  # noqa: E402

BASE = ROOT / "benchmarks" / "binding_envelope.toml"
RATES = (3.0, 5.0, 8.0, 10.0, 15.0)


def scenario_for(b: float):
    data = copy.deepcopy(tomllib.loads(BASE.read_text()))
    data["arm"] = str((BASE.parent / data["arm"]).resolve())
    for side in ("low", "high"):
        data["envelope"][side]["b"] = float(b)
    data["name"] = f"binding_envelope_b{b:g}"
    return scenario_from_mapping(data)


def measure(r) -> dict:
    e, lo, hi = r.e, r.env_low, r.env_high
    share = np.where(e >= 0, e / hi, -e / lo)
    inside = (e < hi) & (e > -lo)
    rows = np.all(inside, axis=1)
    gamma = barrier_partials(e[rows], hi[rows], lo[rows])[3]
    uses = bool(r.meta.get("gains", {}).get("barrier", False))
    v = r.violation
    return {
        "kept": v is None and r.reached_end,
        "left_at": None if v is None else float(v.t),
        "share": float(share.max()),
        "gamma_peak": float(gamma.max()) if uses and gamma.size else None,
        "rms": [float(x) for x in np.sqrt(np.mean(e**2, axis=0))],
        "peak_torque": [float(x) for x in np.abs(r.tau_m).max(axis=0)],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--b", type=float, nargs="+", default=list(RATES))
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    labels = list(tomllib.loads(BASE.read_text())["controllers"])
    start = time.time()
    out: dict[str, dict[str, dict]] = {}
    for b in args.b:
        sc = scenario_for(b)
        sc.validate()
        out[f"{b:g}"] = {lab: measure(run_scenario(sc, lab, progress=False)) for lab in labels}
    print(f"# binding envelope  {time.strftime('%Y-%m-%d %H:%M')}  "
          f"({time.time() - start:.0f} s)\n")
    print("| controller | " + " | ".join(f"b = {b}" for b in out) + " |")
    print("|---|" + "---|" * len(out))
    for lab in labels:
        cells = []
        for res in out.values():
            m = res[lab]
            head = "kept" if m["kept"] else f"**left** ({m['left_at']:.3f} s)"
            gp = "" if m["gamma_peak"] is None else f", γ {m['gamma_peak']:.3g}"
            cells.append(f"{head}: {100 * m['share']:.1f} %{gp}")
        print(f"| {lab} | " + " | ".join(cells) + " |")
    print("\ncell: kept / left (time), largest share of the envelope used, γ's peak (barrier "
          "controllers)")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
