"""Time series of the page's plots: one shared time axis for every run, at most
:data:`MAX_POINTS` points per series, and a cursor at the current time.

Long runs are reduced by min/max buckets (two points per bucket, so chattering torques keep
their envelope instead of aliasing). The cursor is drawn as a series of three points at the
current time (from below to above the plot, on a scale of its own), inserted into the shared
time axis.
NaN marks "no value" (a run that ended earlier, an unconstrained envelope), so every plot has
a fixed y range (uPlot's auto-ranging does not skip NaN).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cdm_arm.runs.palette import style_of
from viewer.data import Run

__all__ = ["MAX_POINTS", "TimeGrid", "PlotSpec", "build_plots", "build_tension_plots",
           "run_styles"]

#: Points per series sent to the page (shared time axis, before the two cursor points).
MAX_POINTS = 2000

#: Dash patterns [px] of runs that share a colour (a variant of a controller, or the same
#: controller twice on one page), after the solid line.
DASHES: tuple[tuple[float, ...] | None, ...] = (None, (7, 4), (2, 3), (10, 3, 2, 3))


def run_styles(runs: list[Run]) -> list[tuple[str, tuple[float, ...] | None]]:
    """(colour, dash) of each run: its controller's colour (:mod:`cdm_arm.runs.palette`, the
    colours of the PNG figures); runs that share a colour get distinct dash patterns; a
    ghost run (``Run.ghost``) is its colour at :data:`GHOST_ALPHA`, dashed."""
    out: list[tuple[str, tuple[float, ...] | None]] = []
    used: dict[str, int] = {}
    for run in runs:
        st = style_of(run.label, run.controller)
        if run.ghost and st.color.startswith("#") and len(st.color) == 7:
            out.append((f"{st.color}{GHOST_ALPHA}", GHOST_DASH))
            continue
        k = used.get(st.color, 0) + (1 if st.dashed and st.color not in used else 0)
        used[st.color] = k + 1
        out.append((st.color, DASHES[k % len(DASHES)]))
    return out

#: A ghost run's line: its colour at this alpha (hex), dashed.
GHOST_ALPHA = "80"
GHOST_DASH = (6.0, 4.0)

BAND_FILL = "rgba(110, 110, 110, 0.13)"
BAND_STROKE = "rgba(90, 90, 90, 0.75)"
CURSOR_STROKE = "#222222"
VIOLATION_COLOR = "#e00000"


class TimeGrid:
    """The shared time axis of the page's plots and the resampling of a run onto it."""

    def __init__(self, runs: list[Run], max_points: int = MAX_POINTS) -> None:
        longest = max(runs, key=lambda r: len(r.t))
        same = all(np.array_equal(r.t, longest.t[: len(r.t)]) for r in runs)
        self.t0 = float(min(r.t[0] for r in runs))
        self.t1 = float(max(r.t[-1] for r in runs))
        if same and len(longest.t) <= max_points:
            self.raw = True
            self.x = np.asarray(longest.t, dtype=float).copy()
            self.n_buckets = 0
        else:
            self.raw = False
            self.n_buckets = max(1, max_points // 2)
            span = max(self.t1 - self.t0, 1e-12)
            self.width = span / self.n_buckets
            left = self.t0 + self.width * np.arange(self.n_buckets)
            self.x = np.column_stack([left + 0.25 * self.width,
                                      left + 0.75 * self.width]).ravel()

    def resample(self, t: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``y(t)`` of one run on the grid; NaN where the run has no sample."""
        y = np.asarray(y, dtype=float)
        out = np.full(len(self.x), np.nan)
        if self.raw:
            out[: len(y)] = y
            return out
        nb = self.n_buckets
        b = np.clip(((t - self.t0) / self.width).astype(int), 0, nb - 1)
        starts = np.searchsorted(b, np.arange(nb), side="left")
        ends = np.searchsorted(b, np.arange(nb), side="right")
        full = ends > starts
        idx = starts[full]
        if idx.size:
            mins = np.fmin.reduceat(y, idx)
            maxs = np.fmax.reduceat(y, idx)
            first = y[idx]
            last = y[ends[full] - 1]
            rising = ~(first > last)
            lo_slot = np.flatnonzero(full) * 2
            out[lo_slot] = np.where(rising, mins, maxs)
            out[lo_slot + 1] = np.where(rising, maxs, mins)
        # Buckets inside the run's span but without a sample (run coarser than the grid).
        inside = (self.x >= t[0]) & (self.x <= t[-1])
        gap = inside & np.isnan(out)
        if gap.any() and len(t) > 1:
            out[gap] = np.interp(self.x[gap], t, y)
        return out

    @property
    def x_range(self) -> tuple[float, float]:
        if self.t1 > self.t0:
            return (self.t0, self.t1)
        return (self.t0 - 0.5, self.t0 + 0.5)

    def nearest(self, t: float) -> int:
        return int(np.clip(np.searchsorted(self.x, t), 0, len(self.x) - 1))


@dataclass
class PlotSpec:
    """One uPlot chart: static series on the shared grid plus the cursor series (last)."""

    title: str
    x: np.ndarray
    series: list[np.ndarray]  # y series, in order (cursor excluded)
    config: list[dict[str, Any]]  # uPlot series options: x, the y series, then the cursor
    bands: list[dict[str, Any]]
    y_range: tuple[float, float]
    nan_series: set[int] = field(default_factory=set)  # markers: NaN at the cursor points
    asinh: float | None = None  # linear threshold of the asinh (log-like) y scale
    x_range: tuple[float, float] = (0.0, 1.0)
    y_range_linear: tuple[float, float] | None = None  # linear axis (default: y_range)

    def scales(self, log_like: bool) -> dict[str, Any]:
        log = log_like and self.asinh is not None
        y_range = self.y_range if log or self.y_range_linear is None else self.y_range_linear
        y: dict[str, Any] = {"auto": False, "range": y_range}
        if log:
            y.update({"distr": 4, "asinh": self.asinh})
        return {"x": {"time": False, "range": self.x_range}, "y": y,
                "cursor": {"auto": False, "range": (0.0, 1.0)}}

    def axes(self, log_like: bool) -> tuple[dict[str, Any], ...] | None:
        """Axis options: decade ticks (computed here) on the asinh scale, else uPlot's."""
        y: dict[str, Any] = {"size": 58, "ticks": {"show": False}}
        if log_like and self.asinh is not None:
            ticks = asinh_ticks(self.y_range, self.asinh)
            y.update({"splits": tuple(ticks), "values": tuple(_tick_label(v) for v in ticks)})
        return ({"ticks": {"show": False}}, y)

    def data_at(self, t: float) -> tuple[np.ndarray, ...]:
        """The chart's data with the cursor at time ``t``.

        The cursor series lives on its own scale ``cursor`` (range 0..1) and sits at −1 (out
        of the plot, clipped) everywhere but at three points inserted at ``t``: −1, 2, −1, a
        vertical line across the plot. It has no NaN: uPlot merges the points that fall in
        one pixel column by min/max, and NaN there would hide the line."""
        t = float(t)
        k = int(np.searchsorted(self.x, t, side="left"))
        xs = np.insert(self.x, k, [t, t, t])
        out: list[np.ndarray] = [xs]
        for i, s in enumerate(self.series):
            if i in self.nan_series:
                v = math.nan
            else:
                v = float(np.interp(t, self.x, s)) if len(self.x) else math.nan
            out.append(np.insert(s, k, [v, v, v]))
        cursor = np.full(len(xs), -1.0)
        cursor[k + 1] = 2.0
        out.append(cursor)
        return tuple(out)


def _tick_label(v: float) -> str:
    if v == 0:
        return "0"
    exp = round(math.log10(abs(v)))
    return f"{'-' if v < 0 else ''}1e{exp}"


def asinh_ticks(y_range: tuple[float, float], threshold: float) -> list[float]:
    """Decade ticks for an asinh y axis: 0 and ±10^k from just above the linear threshold up
    to the range, at most 4 per side (every other decade when there are more)."""
    lo, hi = y_range
    top = max(abs(lo), abs(hi))
    if not (top > 0 and threshold > 0):
        return [0.0]
    k0 = math.ceil(math.log10(threshold * 3.0))
    k1 = math.floor(math.log10(top))
    ks = list(range(k0, k1 + 1))
    if len(ks) > 4:
        ks = ks[::-1][::2][::-1]
    ticks = [0.0]
    for k in ks:
        v = 10.0 ** k
        if v <= hi:
            ticks.append(v)
        if -v >= lo:
            ticks.append(-v)
    return sorted(ticks)


def _nice_range(lo: float, hi: float, pad: float = 0.08) -> tuple[float, float]:
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return (-1.0, 1.0)
    if hi - lo <= 1e-15 * max(1.0, abs(hi), abs(lo)):
        half = max(abs(hi), abs(lo), 1e-9) * 0.5 + 1e-9
        return (lo - half, hi + half)
    d = (hi - lo) * pad
    return (float(lo - d), float(hi + d))


def _distinct_envelopes(runs: list[Run], j: int) -> list[Run]:
    """The runs whose envelope of joint j is drawn: one per distinct envelope, the longest
    run of each (runs that end at different times share their envelope: it is one band with
    one legend entry), none for an unconstrained joint."""
    kept: list[Run] = []
    for run in sorted(runs, key=lambda r: -len(r.t)):
        low, high = run.env_low[:, j], run.env_high[:, j]
        if not (np.isfinite(low).any() or np.isfinite(high).any()):
            continue
        same = False
        for other in kept:
            k = len(run.t)  # other is at least as long
            same = (np.array_equal(run.t, other.t[:k])
                    and np.allclose(low, other.env_low[:k, j], equal_nan=True)
                    and np.allclose(high, other.env_high[:k, j], equal_nan=True))
            if same:
                break
        if not same:
            kept.append(run)
    order = {id(r): i for i, r in enumerate(runs)}
    return sorted(kept, key=lambda r: order[id(r)])


def _axis_runs(runs: list[Run]) -> list[bool]:
    """Which runs set a plot's y range: the current runs, not the ghosts of the runs before a
    change (a diverged ghost at ±4e4 N·m would flatten every good run); the ghosts only when
    there is nothing else. A ghost outside the range is clipped by the axis."""
    current = [not r.ghost for r in runs]
    return current if any(current) else [True] * len(runs)


def _range_of(run: Run, s: np.ndarray) -> tuple[float, float]:
    """(min, max) of one run's series for the axis; for a run that diverged, its 0.5 and 99.5
    percentiles (the samples before it blew up set the scale; the blow-up is clipped)."""
    finite = s[np.isfinite(s)]
    if not finite.size:
        return math.inf, -math.inf
    if run.metrics.get("diverged"):
        lo, hi = np.percentile(finite, [0.5, 99.5])
        return float(lo), float(hi)
    return float(finite.min()), float(finite.max())


def _finite_max(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(a.max()) if a.size else -math.inf


def _finite_min(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(a.min()) if a.size else math.inf


def _line(label: str, color: str, width: float = 1.5, dash: tuple[float, ...] | None = None
          ) -> dict[str, Any]:
    cfg: dict[str, Any] = {"label": label, "stroke": color, "width": width,
                           "points": {"show": False}}
    if dash:
        cfg["dash"] = dash
    return cfg


def _cursor_cfg() -> dict[str, Any]:
    return {"label": "now", "stroke": CURSOR_STROKE, "width": 1.5, "dash": (5, 3),
            "scale": "cursor", "points": {"show": False}}


def _violation_cfg(label: str) -> dict[str, Any]:
    # No line (a zero width is ignored by the canvas: transparent stroke), only the point.
    return {"label": f"violation ({label})", "stroke": "rgba(0, 0, 0, 0)", "width": 1,
            "points": {"show": True, "size": 11, "width": 2, "stroke": VIOLATION_COLOR,
                       "fill": "#ffdddd"}}


def build_plots(runs: list[Run], grid: TimeGrid) -> tuple[list[PlotSpec], list[PlotSpec]]:
    """Per joint: the error plot (every run, the envelope band(s), violation markers) and
    the motor-torque plot (every run)."""
    names = runs[0].joint_names
    styles = run_styles(runs)
    on_axis = _axis_runs(runs)
    err_plots: list[PlotSpec] = []
    tau_plots: list[PlotSpec] = []
    for j, joint in enumerate(names):
        # ------------------------------------------------ error and envelope
        series: list[np.ndarray] = []
        config: list[dict[str, Any]] = [{"label": "t [s]"}]
        lo, hi = math.inf, -math.inf
        e_abs = 0.0
        for r, run in enumerate(runs):
            s = grid.resample(run.t, run.e[:, j])
            series.append(s)
            config.append(_line(run.label, styles[r][0], dash=styles[r][1]))
            if on_axis[r]:
                s_lo, s_hi = _range_of(run, s)
                lo, hi = min(lo, s_lo), max(hi, s_hi)
                e_abs = max(e_abs, abs(s_lo) if math.isfinite(s_lo) else 0.0,
                            abs(s_hi) if math.isfinite(s_hi) else 0.0)
        e_lo, e_hi = lo, hi  # the errors alone: the linear axis zooms on them
        bands: list[dict[str, Any]] = []
        envelopes: list[tuple[np.ndarray, np.ndarray, str]] = []
        for run in _distinct_envelopes(runs, j):
            low = np.where(np.isfinite(run.env_low[:, j]), run.env_low[:, j], np.nan)
            high = np.where(np.isfinite(run.env_high[:, j]), run.env_high[:, j], np.nan)
            envelopes.append((grid.resample(run.t, high), grid.resample(run.t, -low),
                              run.label))
        for s_hi, s_lo, label in envelopes:
            suffix = f" ({label})" if len(envelopes) > 1 else ""
            series.append(s_hi)
            config.append(_line(f"Ω_H{suffix}", BAND_STROKE, 1.0))
            series.append(s_lo)
            config.append(_line(f"−Ω_L{suffix}", BAND_STROKE, 1.0))
            bands.append({"series": (len(series) - 1, len(series)), "fill": BAND_FILL})
            lo, hi = min(lo, _finite_min(s_lo)), max(hi, _finite_max(s_hi))
        nan_series: set[int] = set()
        for r, run in enumerate(runs):
            v = run.violation
            if v is None or v.get("joint") != joint:
                continue
            try:
                tv, ev = float(v["t"]), float(v["error"])
            except (KeyError, TypeError, ValueError):
                continue
            m = np.full(len(grid.x), np.nan)
            m[grid.nearest(tv)] = ev
            nan_series.add(len(series))
            series.append(m)
            config.append(_violation_cfg(run.label))
            if on_axis[r]:
                lo, hi = min(lo, ev), max(hi, ev)
                e_lo, e_hi = min(e_lo, ev), max(e_hi, ev)
        config.append(_cursor_cfg())
        y_range = _nice_range(lo, hi)
        asinh = None
        if e_abs > 0 and math.isfinite(e_abs):
            asinh = 10.0 ** math.floor(math.log10(e_abs)) / 10.0
        err_plots.append(PlotSpec(
            title=f"e(t): {joint} [rad]", x=grid.x, series=series, config=config,
            bands=bands, y_range=y_range, nan_series=nan_series, asinh=asinh,
            x_range=grid.x_range, y_range_linear=_nice_range(e_lo, e_hi)))

        # ------------------------------------------------ motor torque
        series = []
        config = [{"label": "t [s]"}]
        lo, hi = math.inf, -math.inf
        for r, run in enumerate(runs):
            s = grid.resample(run.t, run.tau_m[:, j])
            series.append(s)
            config.append(_line(run.label, styles[r][0], dash=styles[r][1]))
            if on_axis[r]:
                s_lo, s_hi = _range_of(run, s)
                lo, hi = min(lo, s_lo), max(hi, s_hi)
        config.append(_cursor_cfg())
        tau_plots.append(PlotSpec(
            title=f"τ_m(t): {joint} [N·m]", x=grid.x, series=series, config=config,
            bands=[], y_range=_nice_range(lo, hi), x_range=grid.x_range))
    return err_plots, tau_plots


def build_tension_plots(runs: list[Run], grid: TimeGrid) -> list[PlotSpec]:
    """Per cable (those of the first run through a routing; none when no run has cables):
    its tension in every run that has that cable, and its finite bounds t_min, t_max
    (dashed grey lines)."""
    first = next((r for r in runs if r.cables is not None), None)
    if first is None or first.cables is None:
        return []
    styles = run_styles(runs)
    plots = []
    for j, name in enumerate(first.cables.names):
        series: list[np.ndarray] = []
        config: list[dict[str, Any]] = [{"label": "t [s]"}]
        lo, hi = 0.0, -math.inf
        for r, run in enumerate(runs):
            if run.cables is None or name not in run.cables.names:
                continue
            s = grid.resample(run.t, run.cables.tensions[:, run.cables.names.index(name)])
            series.append(s)
            config.append(_line(run.label, styles[r][0], dash=styles[r][1]))
            lo, hi = min(lo, _finite_min(s)), max(hi, _finite_max(s))
        for bound, label in ((first.cables.tension_min[j], "t_min"),
                             (first.cables.tension_max[j], "t_max")):
            if math.isfinite(bound):
                series.append(np.full(len(grid.x), float(bound)))
                config.append(_line(label, BAND_STROKE, 1.0, (4.0, 3.0)))
                lo, hi = min(lo, float(bound)), max(hi, float(bound))
        config.append(_cursor_cfg())
        plots.append(PlotSpec(title=f"tension: {name} [N]", x=grid.x, series=series,
                              config=config, bands=[], y_range=_nice_range(lo, hi),
                              x_range=grid.x_range))
    return plots
