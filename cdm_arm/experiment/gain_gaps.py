"""Automatic gains never left silently in a gap: remedies when the tuner finds no stable set,
and the warning, with the numbers, when no remedy helps.

:func:`cdm_arm.tuning.tune` picks each joint's M̄ in its stable window; when a joint has no
window (or the cases' windows do not overlap) it still returns gains, in the gap, and the
coupled linear loop may then be unstable (spectral radius >= 1: the run drifts out of its
envelope after some seconds). :func:`tune_without_gaps` checks the result and, if it is not
stable, tries the remedies of :data:`REMEDIES` in order (each only when the scenario does not
pin the gains it changes), re-tuning with each: lower adaptive or surface gains. The
estimator remedies listed (the averaged TDE form of SPEC section 4, a TDE low-pass filter)
are never applied to one controller alone: the estimator is the experiment's (the scenario's
``[tde]`` table, the same for every TDE-based controller), so they are what the final
warning suggests, not what the tuner changes. The first set
whose every joint has its M̄ inside its window and whose coupled loop has a spectral radius
below 1 is taken, and said. If none is, the original gains are kept and
:attr:`GapReport.problems` says which joint, with what numbers, and what would fix it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..control.tde import TDE_KEYS
from ..control.tuning import RunModel, Tuning, is_auto, tune

__all__ = ["REMEDIES", "GapReport", "tune_without_gaps", "instability"]

_AVERAGED = ("the averaged TDE estimator (tde_averaged = true)", {"tde_averaged": True})
_FILTER = ("a lower TDE bandwidth (tde_filter_hz = 100)", {"tde_filter_hz": 100.0})
#: Per controller, the remedies tried in order: (what it is, the gains it sets).
REMEDIES: dict[str, tuple[tuple[str, dict[str, Any]], ...]] = {
    "astmftsm": (
        _AVERAGED,
        ("a lower adaptive-gain floor (mu = 0.05)", {"mu": 0.05}),
        ("a slower sliding surface (varpi = 4)", {"varpi": 4.0}),
        _FILTER,
    ),
    "astmftsm_robust": (
        _AVERAGED,
        ("a lower adaptive-gain floor (mu = 0.05)", {"mu": 0.05}),
        ("a slower sliding surface (varpi = 4)", {"varpi": 4.0}),
        _FILTER,
    ),
    "nftsm": (
        _AVERAGED,
        ("lower adaptive gains (rho1_min = rho1_init = 1)", {"rho1_min": 1.0, "rho1_init": 1.0}),
        ("a slower surface (k1 = k2 = 0.7)", {"k1": 0.7, "k2": 0.7}),
        ("lower adaptive and surface gains (rho1 fixed at 0.5, k1 = k2 = 0.7)",
         {"rho1_min": 0.5, "rho1_init": 0.5, "rho1_max": 0.5, "k1": 0.7, "k2": 0.7}),
        _FILTER,
    ),
    "tdc": (
        _AVERAGED,
        _FILTER,
    ),
}


@dataclass(frozen=True)
class GapReport:
    """The automatic gains of one controller and whether they are stable.

    Attributes:
        tuning: The gains chosen (with the remedy, when one was needed and found).
        remedy: What was changed to get a stable set (``None``: nothing was needed, or
            nothing helped).
        problems: One line per reason the gains are not stable (empty: stable), each naming
            the joint and the numbers, then one line with the remedies tried and what would
            fix it.
        tried: The remedies tried, in order.
    """

    tuning: Tuning
    remedy: str | None = None
    problems: tuple[str, ...] = ()
    tried: tuple[str, ...] = ()

    @property
    def stable(self) -> bool:
        return not self.problems

    def describe(self) -> dict[str, Any]:
        """JSON-able: stable or not, the remedy, the problems (for metrics.json)."""
        return {"stable": self.stable, "remedy": self.remedy, "problems": list(self.problems),
                "remedies_tried": list(self.tried)}


def instability(tuning: Tuning, run: RunModel) -> list[str]:
    """Why ``tuning`` is not stable on ``run`` (empty: every joint's M̄ inside its window and
    the coupled loop's spectral radius below 1)."""
    out = list(tuning.problems(run.dt))
    if tuning.coupled_radius >= 1.0 and not any("coupled arm" in line for line in out):
        out.append(f"the coupled arm's linear loop is unstable (spectral radius "
                   f"{tuning.coupled_radius:.6f} >= 1)")
    return out


def _what_would_fix(tuning: Tuning, run: RunModel) -> str:
    """The joints whose windows are empty or missed, their motor and link inertias, and what
    would give them a window."""
    Mb = np.broadcast_to(np.asarray(tuning.gains["M_bar"], dtype=float), (run.n,))
    lines = []
    for i, w in enumerate(tuning.windows):
        if w.window is not None and w.contains(float(Mb[i])):
            continue
        J, m_hi = float(run.J[i]), float(run.m_range[i, 2])
        if J < 0.5 * m_hi:
            lines.append(f"joint {w.joint}: its motor inertia J = {J:.3g} kg·m² is below the "
                         f"largest link inertia it drives over the move, M_ii = {m_hi:.3g}: a "
                         f"transmission with J near {m_hi:.3g} (the default rule of a "
                         "scenario), a shorter control_period or a stiffer cable gives it a "
                         "window")
        else:
            lines.append(f"joint {w.joint}: J + M_ii = {w.inertia[0]:.3g} .. "
                         f"{w.inertia[1]:.3g} kg·m²: a shorter control_period, a stiffer "
                         "cable, or gains pinned lower give it a window")
    if not lines:
        lines.append("every joint has its window but the joints' coupling destabilises the "
                     "arm: a shorter control_period or pinned lower gains (cdm-arm check "
                     "shows the windows)")
    return "; ".join(lines)


def tune_without_gaps(kind: str, run: RunModel, given: Mapping[str, Any] | None = None
                      ) -> GapReport:
    """:func:`~cdm_arm.tuning.tune`, then the remedies of :data:`REMEDIES` if its gains are
    not stable (see the module docstring)."""
    given = dict(given or {})
    first = tune(kind, run, given)
    problems = instability(first, run)
    if not problems:
        return GapReport(first)
    # The estimator is the experiment's ([tde], one for every TDE-based controller, so that
    # a comparison is fair): a remedy never changes it for one controller.
    pinned = {k for k, v in given.items() if not is_auto(v)} | set(TDE_KEYS.values())
    own = [r for r in REMEDIES.get(kind, ()) if not set(r[1]) & pinned]
    trials = list(own)
    if own and own[0] is _AVERAGED:
        trials += [(f"{_AVERAGED[0]} and {what}", {**_AVERAGED[1], **gains})
                   for what, gains in own[1:]]
    tried = []
    for what, gains in trials:
        tried.append(what)
        candidate = tune(kind, run, {**given, **gains})
        if not instability(candidate, run):
            return GapReport(candidate, remedy=what, tried=tuple(tried))
    fix = _what_would_fix(first, run)
    tail = (f"tried {', '.join(tried)}: none gives a stable set" if tried else
            "the scenario pins the gains the tuner's remedies would change")
    return GapReport(first, None, (*problems, f"no stable automatic gains ({tail}); what "
                                   f"would fix it: {fix}"), tuple(tried))
