"""The objective of ``cdm-arm optimize``: the score of one trial's runs, the envelope kept
first, then the RMS error with a torque-variation penalty (:func:`objective`), and the
numbers the tables show of a set of runs (:func:`trial_metrics`)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ...errors import ScenarioError

__all__ = ["PENALTY", "TV_WEIGHT", "LOG_CLIP", "kept", "run_cost", "objective",
           "trial_metrics"]

#: Penalty of one run that leaves its envelope or diverges. The mean cost of the kept runs
#: lies within ±LOG_CLIP (1 + TV_WEIGHT) = ±45, a range narrower than one penalty: so one more
#: run kept always wins, whatever the errors (a lexicographic order: kept runs, then cost).
PENALTY = 1000.0
#: Weight of log10(torque variation) against log10(RMS error) in the run cost. The error is
#: the primary measure (the paper's); chattering is penalised at half its weight: a tenfold
#: rise in torque variation must buy at least a √10 ≈ 3.2-fold drop in RMS error.
TV_WEIGHT = 0.5
#: Each log10 term of the run cost is clipped to ±LOG_CLIP (a zero, non-finite or absurd
#: value goes to an end; no physical run is near it).
LOG_CLIP = 30.0


def kept(row: Mapping[str, Any]) -> bool:
    """The run kept its envelope to the end and did not diverge."""
    return row["envelope_violation"] is None and row["diverged"] is None


def _worst(row: Mapping[str, Any], key: str) -> float:
    """Largest over joints of per-joint metric ``key`` (``inf`` if one is missing)."""
    vals = [math.inf if v is None else float(v) for v in row[key]]
    return max(vals) if vals else math.inf


def _log10(x: float) -> float:
    if not x > 0.0:  # zero or NaN
        return -LOG_CLIP if x == 0.0 else LOG_CLIP
    return min(LOG_CLIP, max(-LOG_CLIP, math.log10(x))) if math.isfinite(x) else LOG_CLIP


def run_cost(row: Mapping[str, Any]) -> float:
    """Cost of one run (a summary of :func:`~cdm_arm.batch.simulate_batch`)::

        c = log10(E / 1 rad) + TV_WEIGHT · log10(V / 1 N·m/s)

    E: the worst joint's RMS tracking error over the run [rad] (``rms_error``); V: the worst
    joint's torque variation Σ|Δτ_m| / T [N·m/s] (``torque_variation``, the chattering
    measure of :meth:`SimulationResult.metrics`). Each term clipped to ±:data:`LOG_CLIP`.
    """
    return (_log10(_worst(row, "rms_error"))
            + TV_WEIGHT * _log10(_worst(row, "torque_variation")))


def objective(rows: Sequence[Mapping[str, Any]]) -> float:
    """The score of one trial's runs (lower is better)::

        J = PENALTY · (runs not kept) + mean of run_cost over the kept runs

    (the worst mean, LOG_CLIP (1 + TV_WEIGHT), if no run is kept). A run that leaves the
    envelope or diverges always costs more than any difference in error: the kept count is
    compared first (:data:`PENALTY`), then the geometric means of E and V.
    """
    if not rows:
        raise ScenarioError("a trial needs at least one run", key="runs", value=0)
    costs = [run_cost(r) for r in rows if kept(r)]
    mean = float(np.mean(costs)) if costs else LOG_CLIP * (1.0 + TV_WEIGHT)
    return PENALTY * (len(rows) - len(costs)) + mean


def trial_metrics(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """What the tables show of a set of runs: runs, kept (count and fraction), the mean over
    the kept runs of the worst joint's RMS error [rad] and torque variation [N·m/s], and the
    objective."""
    ok = [r for r in rows if kept(r)]

    def mean(key: str) -> float | None:
        return float(np.mean([_worst(r, key) for r in ok])) if ok else None

    return {"runs": len(rows), "kept": len(ok), "kept_fraction": len(ok) / len(rows),
            "diverged": sum(r["diverged"] is not None for r in rows),
            "rms_error_worst_joint_mean": mean("rms_error"),
            "torque_variation_worst_joint_mean": mean("torque_variation"),
            "objective": objective(rows)}


