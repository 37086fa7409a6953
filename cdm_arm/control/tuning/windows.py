"""Stable windows of the TDE gain M̄ (docs/tuning.md): the interval of M̄ over which one
joint's closed loop is stable (:func:`stable_window`, a log-grid scan refined by bisection),
the M̄ chosen inside it with a margin (:func:`pick_in_window`), and every joint's window over
the inertias the reference visits (:func:`joint_windows`, :class:`JointWindow`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .loop_model import (
    _STABLE,
    JointModel,
    OuterLoop,
    _Affine,
    _joint_filter,
    _joint_loop,
)

__all__ = ["stable_window", "pick_in_window", "joint_windows", "JointWindow", "MARGIN",
           "GAIN_MARGIN"]

#: Multiplicative margin the chosen M̄ keeps to both window ends when the window allows it
#: (:func:`pick_in_window`).
MARGIN = 2.0
#: Smallest multiplicative margin (both window ends) the auto gains must leave M̄: 2, i.e.
#: the classical 6 dB gain margin (the ratio hi / lo of the window is at least 4).
GAIN_MARGIN = 2.0


#: Scan range of M̄ relative to the joint's total inertia J + m.
_SCAN = (1e-7, 10.0)


def stable_window(model: JointModel, outer: OuterLoop, dt: float, delay: int = 1,
                  filter_hz: float | None = None, points: int = 40,
                  rtol: float = 1e-3, averaged: bool = False) -> tuple[float, float] | None:
    """[M̄_lo, M̄_hi] [kg·m²] of the one-joint ``model``: the widest interval (in log) of M̄
    whose closed loop is stable, ``None`` if none is. Scan ``points`` values on a log grid
    of (1e-7 .. 10) (J + m) (a factor 1.6 apart), then bisect both ends to relative precision
    ``rtol``."""
    if model.n != 1:
        raise ValueError("stable_window takes a one-joint model")
    loop = _Affine(model, outer, dt, delay, filter_hz, averaged)
    total = float(model.J[0] + model.M[0, 0])
    grid = total * np.geomspace(*_SCAN, points)
    ok = loop.radii(grid) < _STABLE
    if not ok.any():
        return None
    # widest run of consecutive stable points
    best, start = (0, 0), None
    for i, s in enumerate([*ok, False]):
        if s and start is None:
            start = i
        elif not s and start is not None:
            if i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    i0, i1 = best[0], best[1] - 1

    def edge(inside: float, outside: float) -> float:
        # Batched bisection: 15 points between the last stable and first unstable M̄.
        while abs(math.log(outside / inside)) > rtol:
            pts = inside * (outside / inside) ** np.linspace(0.0, 1.0, 17)[1:-1]
            ok_pts = loop.radii(pts) < _STABLE
            k = int(np.argmin(ok_pts)) if not ok_pts.all() else len(pts)
            inside = float(pts[k - 1]) if k > 0 else inside
            outside = float(pts[k]) if k < len(pts) else outside
        return inside

    lo = grid[i0] if i0 == 0 else edge(float(grid[i0]), float(grid[i0 - 1]))
    hi = grid[i1] if i1 == len(grid) - 1 else edge(float(grid[i1]), float(grid[i1 + 1]))
    return float(lo), float(hi)


def pick_in_window(lo: float, hi: float, margin: float = MARGIN) -> float:
    """M̄ in [lo, hi] keeping the multiplicative margin ``min(margin, √(hi/lo))`` to both ends,
    as close to the top as that allows (the top gives the fastest TDE).

    Both ends are limits on a ratio (M̄ against the inertia the TDE loop drives), so a margin
    is a factor; the geometric mean √(lo hi) maximises the smaller of the two factors, and is
    the choice when the window is narrower than ``margin²``. In a wide window the geometric
    mean would throw away TDE bandwidth (tracking and disturbance rejection) for margin nobody
    needs: there M̄ = hi / margin, half the top with the default margin 2 (6 dB, the classical
    gain margin). Measured on the issue's acceptance scenarios (benchmarks/any_arm.py): hi / 4
    kept less of the envelope on every 6-7 joint arm than hi / 2 (Z1 TDC: 3.8 vs 4.7 mrad of
    5.5; talos_arm's arm_left_5 left it under TDC at hi / 4).
    """
    if not 0 < lo <= hi:
        raise ValueError(f"not a window: [{lo}, {hi}]")
    return hi / min(margin, math.sqrt(hi / lo))


@dataclass(frozen=True)
class JointWindow:
    """The stable window of one joint, over the cases of its law and the inertias it sees.

    Attributes:
        joint: Joint name. inertia: (min, max) of J + M_ii over the poses [kg·m²].
        window: (M̄_lo, M̄_hi) [kg·m²], the intersection over cases and poses; ``None`` if empty.
        cases: Per case label, its own window (``None``: no stable M̄).
        ends: (largest lower edge, smallest upper edge) over the cases: the window, or when
            the cases' windows do not overlap, the gap between them (lo > hi); ``None`` if a
            case has no window at all.
    """

    joint: str
    inertia: tuple[float, float]
    window: tuple[float, float] | None
    cases: dict[str, tuple[float, float] | None] = field(default_factory=dict)
    ends: tuple[float, float] | None = None

    def contains(self, M_bar: float) -> bool:
        return self.window is not None and self.window[0] <= M_bar <= self.window[1]


def joint_windows(names: Sequence[str], J: np.ndarray, m_range: np.ndarray, k_s: np.ndarray,
                  d_s: np.ndarray, d_m: np.ndarray, f_v: np.ndarray,
                  loops: Sequence[OuterLoop], dt: float, delay: int = 1,
                  filter_hz: float | None = None, averaged: bool = False
                  ) -> list[JointWindow]:
    """Per joint i, the window of M̄ stable for every outer-loop case and the link inertias
    ``m_range[i] = (m_free, m_held_min, m_held_max)`` [kg·m²] (or ``(m_min, m_max)``: both
    ends for both edges).

    The lower edge is a rigid-body limit (the TDE loop too slow for the outer loop, at the low
    frequencies where every other joint is held by its own controller): it is taken over the
    held inertias M_ii. The upper edge is the cable mode's, at frequencies where the other
    links swing on their own cables: it is taken over all three, the free inertia
    1 / (M⁻¹)_ii included.
    """
    out = []
    for i, name in enumerate(names):
        cases: dict[str, tuple[float, float] | None] = {}
        lo, hi, some_none = 0.0, math.inf, False
        ms = np.asarray(m_range[i], dtype=float).tolist()
        low_edge = set(ms[1:]) if len(ms) == 3 else set(ms)
        for loop in loops:
            one = _joint_loop(loop, i)
            for m in sorted(set(ms)):
                model = JointModel.single(J[i], m, k_s[i], d_s[i], d_m[i], f_v[i])
                w = stable_window(model, one, dt, delay, _joint_filter(filter_hz, i),
                                  averaged=averaged)
                label = f"{loop.label}, m = {m:.3g}" if loop.label else f"m = {m:.3g}"
                cases[label] = w
                if w is None:
                    some_none = True
                else:
                    lo = max(lo, w[0]) if m in low_edge else lo
                    hi = min(hi, w[1])
        held = ms[1:] if len(ms) == 3 else ms
        inertia = (float(J[i] + min(held)), float(J[i] + max(held)))
        ends = None if some_none else (lo, hi)
        out.append(JointWindow(name, inertia, (lo, hi) if ends and lo <= hi else None, cases,
                               ends))
    return out
