"""The figures of runs, comparisons and sweeps (matplotlib, no screen needed).

Every plotting function returns its figures (:class:`Plot`: the matplotlib ``Figure`` and,
when an output folder is given, the PNG written), so a notebook can show them without files.
The figures are built without pyplot (no backend is switched, no global figure kept).
Colours come from :mod:`cdm_arm.runs.palette`: one per controller, the same in the viewer.

Compare figures follow the paper's layout, per joint j (1-based), controllers overlaid:
``fig{3j-2}_tracking_<joint>.png``, ``fig{3j-1}_error_<joint>.png`` (with the envelope band),
``fig{3j}_torque_<joint>.png`` (``<joint>``: the joint name's slug,
:func:`cdm_arm.names.unique_slugs`: a name is never a path); plus ``error_envelope.png`` (every
joint, a grid that grows with the number of joints). Every error figure shows the error against
its own bound, in two panels per joint: the normalised error (:func:`normalised_error`: e/Ω_H
above 0, e/Ω_L below, so the envelope is ±1 for every joint and envelope shape) and the error
in its band −Ω_L..Ω_H [rad], both on symlog axes (linear near 0, logarithmic beyond: a 1e-5 rad
error and a 0.1 rad bound are both readable); the largest error is drawn first (behind),
legends sit outside the axes, a violation is marked and has a legend entry.

Sweep plots: ``kept_vs_<dimension>.png`` for each dimension the sweep actually varied, and
``kept_by_dimension.png`` with all of them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_open
from ..names import mpl_escape, unique_slugs
from ..simulation.result import SimulationResult
from .palette import style_of

__all__ = ["Plot", "plot_run", "plot_compare", "plot_error_envelope", "plot_sweep",
           "varied_dimensions", "joint_grid", "new_figure", "save_figure", "SWEEP_PLOT_NAMES",
           "compare_figure_names", "sweep_plot_names", "normalised_error"]


@dataclass(frozen=True)
class Plot:
    """One figure.

    Attributes:
        name: Its file name (``error_envelope.png``).
        figure: The matplotlib ``Figure``.
        path: Where it was written, or ``None`` (no output folder given).
    """

    name: str
    figure: Any
    path: Path | None = None


def new_figure(width: float, height: float) -> Any:
    """A matplotlib Figure of ``width`` x ``height`` inches, constrained layout, not managed
    by pyplot (nothing to close, no backend switched)."""
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def save_figure(fig: Any, path: Path, dpi: int = 110) -> Path:
    """Write ``fig`` to ``path`` (atomically, :func:`cdm_arm.atomic.atomic_open`); returns
    ``path``."""

    with atomic_open(path) as fh:
        fig.savefig(fh, dpi=dpi, format=Path(path).suffix.lstrip(".") or "png")
    return path


def _emit(fig: Any, name: str, out: Any, dpi: int = 110) -> Plot:
    if out is None:
        return Plot(name, fig, None)
    path = out.claim(name) if hasattr(out, "claim") else out / name
    return Plot(name, fig, save_figure(fig, path, dpi))


def _out(out_dir: Any) -> Any:
    """``None``, a held :class:`cdm_arm.outdir.OutDir` (each figure is listed in its
    manifest before it is written), or a folder path (created if missing)."""
    if out_dir is None or hasattr(out_dir, "claim"):
        return out_dir
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return out


def joint_grid(n: int, max_cols: int = 2) -> tuple[int, int]:
    """(rows, columns) of a per-joint grid: one column up to 3 joints, then ``max_cols``."""
    cols = 1 if n <= 3 else min(max_cols, n)
    return math.ceil(n / cols), cols


def _line_kw(label: str, lw: float = 1.0) -> dict[str, Any]:
    st = style_of(label)
    return {"color": st.color, "lw": lw, "ls": "--" if st.dashed else "-",
            "label": mpl_escape(label)}


def compare_figure_names(joint_names: Sequence[str]) -> list[str]:
    """The PNG names :func:`plot_compare` writes for joints ``joint_names``, in order (each
    joint's three figures, then ``error_envelope.png``)."""
    slugs = unique_slugs(joint_names)
    return [f"fig{3 * j + k + 1}_{kind}_{slugs[joint]}.png"
            for j, joint in enumerate(joint_names)
            for k, kind in enumerate(("tracking", "error", "torque"))] + ["error_envelope.png"]


#: Legend label of the violation marker (one entry, whatever the run).
VIOLATION_LABEL = "left the envelope (first sample)"


def normalised_error(e: np.ndarray, env_low: np.ndarray, env_high: np.ndarray) -> np.ndarray:
    """The error as a share of its own bound [-]: ê = e / Ω_H where e ≥ 0 and e / Ω_L where
    e < 0 (SPEC's envelope −Ω_L < e < Ω_H becomes −1 < ê < 1 for every joint and envelope
    shape); 0 where the bound is infinite (no envelope), ±inf where it is 0."""
    e = np.asarray(e, dtype=float)
    bound = np.where(e >= 0, env_high, env_low)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(np.isinf(bound), 0.0, e / bound)
    return np.where(np.isnan(out), 0.0, out)


def _finite_envelope(r: SimulationResult, j: int) -> bool:
    return bool(np.all(np.isfinite(r.env_low[:, j])) and np.all(np.isfinite(r.env_high[:, j])))


def _linthresh(traces: Sequence[np.ndarray]) -> float:
    """Linear range of a symlog axis: the decade of the smallest trace's RMS, so that every
    trace sits mostly in the logarithmic part and the smallest error stays readable."""
    rms = [float(np.sqrt(np.mean(x[np.isfinite(x)] ** 2))) for x in traces if np.isfinite(x).any()]
    rms = [v for v in rms if v > 0]
    return 10.0 ** math.floor(math.log10(min(rms))) if rms else 1e-6


def _largest_first(runs: Mapping[str, np.ndarray]) -> list[str]:
    """Labels ordered by their trace's peak |value|, largest first: drawn first (behind), so
    the smallest trace is drawn last, on top."""
    def peak(x: np.ndarray) -> float:
        x = np.abs(x[np.isfinite(x)])
        return float(x.max()) if x.size else 0.0

    return sorted(runs, key=lambda c: -peak(runs[c]))


def _symlog(ax, lin: float, top: float) -> None:
    """A symlog y axis from −top to top, linear within ±lin; ticks at 0 and at whole decades
    above lin (every other one when there are many, always 10^0 when it is in range)."""
    from matplotlib.ticker import FixedLocator, NullLocator

    ax.set_yscale("symlog", linthresh=lin, linscale=0.5)
    ax.set_ylim(-top, top)
    k_low, k_high = round(math.log10(lin)) + 1, math.floor(math.log10(top))
    step = 1 if k_high - k_low < 5 else 2
    ks = [k for k in range(k_high, k_low - 1, -1) if (k_high - k) % step == 0
          or (k == 0 and k_low <= 0 <= k_high)]
    ticks = sorted({0.0, *(10.0 ** k for k in ks), *(-(10.0 ** k) for k in ks)})
    ax.yaxis.set_major_locator(FixedLocator(ticks))
    ax.yaxis.set_minor_locator(NullLocator())
    ax.axhline(0.0, color="0.5", lw=0.5, zorder=1)


def _error_panels(normal_ax, abs_ax, results: Mapping[str, SimulationResult], j: int,
                  joint: str) -> None:
    """One joint's error against its bound: left the normalised error ê (bound ±1), right
    the absolute error e [rad] inside its band −Ω_L..Ω_H; both on symlog axes (linear near
    0, logarithmic beyond), every run overlaid, the largest error behind."""
    first = next(iter(results.values()))
    env = _finite_envelope(first, j)
    errs = {c: r.e[:, j] for c, r in results.items()}
    order = _largest_first(errs)
    # -- absolute error in its band
    if env:
        lo, hi = first.env_low[:, j], first.env_high[:, j]
        abs_ax.fill_between(first.t, -lo, hi, color="0.88", lw=0, zorder=0,
                            label="envelope −Ω_L < e < Ω_H")
        abs_ax.plot(first.t, hi, color="0.5", lw=0.8, zorder=1)
        abs_ax.plot(first.t, -lo, color="0.5", lw=0.8, zorder=1)
        span = max(float(np.max(hi)), float(np.max(lo)))
    else:
        span = 0.0
    peak = max(float(np.nanmax(np.abs(x))) if np.isfinite(x).any() else 0.0
               for x in errs.values())
    for z, ctrl in enumerate(order):
        abs_ax.plot(results[ctrl].t, errs[ctrl], **_line_kw(ctrl) | {"alpha": 0.9,
                                                                     "zorder": 2 + z})
    _symlog(abs_ax, _linthresh(list(errs.values())), 1.3 * max(span, peak, 1e-9))
    abs_ax.set_ylabel("e [rad]")
    abs_ax.set_title(f"{joint}: error e = q − q_d in its envelope", fontsize=9)
    # -- normalised error, bound ±1
    normal = {c: normalised_error(r.e[:, j], r.env_low[:, j], r.env_high[:, j])
              for c, r in results.items()}
    if env:
        top = max(1.6, 1.3 * max(float(np.max(np.abs(x[np.isfinite(x)]), initial=0.0))
                                 for x in normal.values()))
        normal_ax.axhspan(1.0, top, color="#f4cccc", lw=0, zorder=0,
                          label="outside the envelope")
        normal_ax.axhspan(-top, -1.0, color="#f4cccc", lw=0, zorder=0)
        normal_ax.axhline(1.0, color="k", lw=1.0, ls="--", zorder=1,
                          label="bound: e / bound = ±1 (e = Ω_H, e = −Ω_L)")
        normal_ax.axhline(-1.0, color="k", lw=1.0, ls="--", zorder=1)
        for z, ctrl in enumerate(order):
            normal_ax.plot(results[ctrl].t, normal[ctrl], **_line_kw(ctrl) | {
                "alpha": 0.9, "zorder": 2 + z})
        _symlog(normal_ax, _linthresh(list(normal.values())), top)
        normal_ax.set_ylabel("e / bound [-]")
        normal_ax.set_title(f"{joint}: error / its bound (e/Ω_H above 0, e/Ω_L below)",
                            fontsize=9)
    else:
        normal_ax.text(0.5, 0.5, "no envelope on this joint", ha="center", va="center",
                       transform=normal_ax.transAxes)
        normal_ax.set_yticks([])
        normal_ax.set_ylabel("e / bound [-]")
    # -- violation markers
    for ctrl, r in results.items():
        v = r.violation
        if v is None or v.joint != r.joint_names[j]:
            continue
        kw = {"marker": "X", "ms": 9, "mew": 1.0, "mec": "k", "ls": "none",
              "color": style_of(ctrl).color, "zorder": 50, "label": VIOLATION_LABEL}
        abs_ax.plot([v.t], [v.error], **kw)
        if env:
            k = int(np.searchsorted(r.t, v.t))
            k = min(k, len(r.t) - 1)
            normal_ax.plot([v.t], [normalised_error(np.array([v.error]), r.env_low[k:k + 1, j],
                                                    r.env_high[k:k + 1, j])[0]], **kw)
    for ax in (normal_ax, abs_ax):
        ax.grid(alpha=0.3)


def _figure_legend(fig, axes, first: Sequence[str] = (), loc: str = "outside lower center",
                   ncols: int | None = None) -> None:
    """One legend for the figure, outside the data, each label once: the labels ``first``
    (the runs, in their order), then the rest, the violation marker last."""
    seen: dict[str, Any] = {}
    for ax in np.ravel(axes):
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(lab, h)
    order = [x for x in first if x in seen] + [x for x in seen if x not in first]
    seen = {x: seen[x] for x in order}
    if VIOLATION_LABEL in seen:
        seen[VIOLATION_LABEL] = seen.pop(VIOLATION_LABEL)
    if seen:
        fig.legend(list(seen.values()), list(seen), loc=loc,
                   ncols=ncols or min(len(seen), 4), fontsize=8)


def _error_grid(results: Mapping[str, SimulationResult], title: str) -> Any:
    """A figure with every joint's two error panels (:func:`_error_panels`), up to two joints
    per row."""
    first = next(iter(results.values()))
    names = first.joint_names
    rows, jcols = joint_grid(len(names))
    fig = new_figure(4.4 * 2 * jcols, 2.6 * rows + 1.1)
    axes = fig.subplots(rows, 2 * jcols, squeeze=False)
    for j in range(rows * jcols):
        r_, c_ = divmod(j, jcols)
        normal_ax, abs_ax = axes[r_, 2 * c_], axes[r_, 2 * c_ + 1]
        if j >= len(names):
            normal_ax.set_visible(False)
            abs_ax.set_visible(False)
            continue
        _error_panels(normal_ax, abs_ax, results, j, mpl_escape(names[j]))
        if r_ == rows - 1 or j + jcols >= len(names):
            normal_ax.set_xlabel("t [s]")
            abs_ax.set_xlabel("t [s]")
    _figure_legend(fig, axes, first=list(results))
    fig.suptitle(title, fontsize=11)
    return fig


def plot_run(r: SimulationResult, out_dir: str | Path | None = None) -> list[Plot]:
    """tracking, error and torque of one run (``tracking.png``, ``error.png``,
    ``torque.png`` when ``out_dir`` is given); one panel per joint (two for the error: its
    share of the bound and its value in the band), in a grid for many joints."""
    out = _out(out_dir)
    n = len(r.joint_names)
    rows, cols = joint_grid(n)
    plots = []
    for kind in ("tracking", "error", "torque"):
        if kind == "error":
            fig = _error_grid({r.controller: r}, f"{r.controller}: error against its bound "
                              "(symlog axes: linear near 0, logarithmic beyond)")
            plots.append(_emit(fig, "error.png", out))
            continue
        fig = new_figure(6.5 * cols, 2.1 * rows + 0.9)
        axes = fig.subplots(rows, cols, sharex=True, squeeze=False).ravel()
        for j, ax in enumerate(axes):
            if j >= n:
                ax.set_visible(False)
                continue
            name = mpl_escape(r.joint_names[j])
            if kind == "tracking":
                ax.plot(r.t, np.degrees(r.q_ref[:, j]), "k--", lw=1, label="q_d", zorder=3)
                ax.plot(r.t, np.degrees(r.q[:, j]), **_line_kw(r.controller, 1.2) | {
                    "label": "q"})
                ax.set_ylabel(f"{name} [deg]")
            else:
                ax.plot(r.t, r.tau_m[:, j], **_line_kw(r.controller, 0.8) | {"label": "τ_m"})
                ax.set_ylabel(f"{name} τ_m [N·m]")
            ax.grid(alpha=0.3)
            if j >= n - cols:  # the lowest panel of its column (the grid may have a gap)
                ax.set_xlabel("t [s]")
                ax.xaxis.set_tick_params(labelbottom=True)
        _figure_legend(fig, axes)
        fig.suptitle(mpl_escape(f"{r.controller}: {kind}"), fontsize=11)
        plots.append(_emit(fig, f"{kind}.png", out))
    return plots


def plot_compare(results: Mapping[str, SimulationResult],
                 out_dir: str | Path | None = None) -> list[Plot]:
    """The paper-layout figures (see the module docstring) with every controller overlaid."""
    out = _out(out_dir)
    first = next(iter(results.values()))
    names = first.joint_names
    files = compare_figure_names(names)
    plots = []
    for j, joint in enumerate(mpl_escape(name) for name in names):  # names are data
        for offset, kind in enumerate(("tracking", "error", "torque")):
            number = 3 * j + offset + 1
            title = f"Fig. {number}: {kind}, joint '{joint}'"
            if kind == "error":
                fig = new_figure(11, 3.9)
                normal_ax, abs_ax = fig.subplots(1, 2)
                _error_panels(normal_ax, abs_ax, results, j, joint)
                for ax in (normal_ax, abs_ax):
                    ax.set_xlabel("t [s]")
                _figure_legend(fig, [normal_ax, abs_ax], first=list(results))
                fig.suptitle(title + ": the error against its bound", fontsize=11)
                plots.append(_emit(fig, files[number - 1], out))
                continue
            fig = new_figure(8, 3.9)
            ax = fig.subplots()
            if kind == "tracking":
                ax.plot(first.t, np.degrees(first.q_ref[:, j]), "k--", lw=1.2, label="q_d",
                        zorder=50)
                for ctrl, r in results.items():
                    ax.plot(r.t, np.degrees(r.q[:, j]), **_line_kw(ctrl) | {"alpha": 0.9})
                ax.set_ylabel(f"{joint}: q [deg]")
            else:
                # The most chattering torque first (behind), the smoothest on top.
                tv = {c: r.tau_m[:, j] - np.median(r.tau_m[:, j]) for c, r in results.items()}
                for z, ctrl in enumerate(_largest_first(
                        {c: np.diff(x) for c, x in tv.items()})):
                    r = results[ctrl]
                    ax.plot(r.t, r.tau_m[:, j], **_line_kw(ctrl, 0.8) | {"alpha": 0.85,
                                                                          "zorder": 2 + z})
                ax.set_ylabel(f"{joint}: τ_m [N·m]")
            ax.set_xlabel("t [s]")
            ax.grid(alpha=0.3)
            _figure_legend(fig, [ax], first=["q_d", *results], ncols=len(results) + 1)
            fig.suptitle(title, fontsize=11)
            plots.append(_emit(fig, files[number - 1], out))
    plots.append(plot_error_envelope(results, out))
    return plots


def plot_error_envelope(results: Mapping[str, SimulationResult],
                        out_dir: str | Path | None = None) -> Plot:
    """``error_envelope.png``: every joint's error against its bound, controllers overlaid;
    per joint two panels (the error as a share of its bound, ±1 at the envelope; the error in
    its band), symlog axes, joints in a grid of up to two joints per row."""
    out = _out(out_dir)
    fig = _error_grid(results, "Each joint's error against its envelope (symlog axes: "
                      "linear near 0, logarithmic beyond)")
    return _emit(fig, "error_envelope.png", out)


# ---------------------------------------------------------------------- sweeps
#: Axis label and log-like x scale of each Variation field a sweep can vary.
DIMENSIONS: dict[str, tuple[str, bool]] = {
    "payload": ("payload at the end effector [kg]", False),
    "mass_scale": ("link mass and inertia scale", False),
    "stiffness_scale": ("cable stiffness scale (k_s)", False),
    "damping_scale": ("cable damping scale (d_s)", False),
    "disturbance_amplitude": ("disturbance amplitude [N·m]", False),
    "disturbance_omega": ("disturbance frequency ω [rad/s]", False),
    "noise_std": ("encoder noise std on q [rad]", True),
    "tde_delay_steps": ("TDE delay L [control periods]", False),
}


#: The files :func:`plot_sweep` may write (gain dimensions aside).
SWEEP_PLOT_NAMES = (*(f"kept_vs_{k}.png" for k in DIMENSIONS), "kept_by_dimension.png")


def sweep_plot_names(gains: Sequence[str] = ()) -> tuple[str, ...]:
    """Every file :func:`plot_sweep` may write for a sweep that samples ``gains`` (names of
    gains dataclass fields: identifiers)."""
    return (*SWEEP_PLOT_NAMES, *(f"kept_vs_gains_{g}.png" for g in gains))


def _variation_value(r: Mapping[str, Any], key: str, base: Mapping[str, float]) -> float:
    var = r["variation"]
    if key.startswith("gains."):
        v = var.get("gains", {}).get(key[len("gains."):])
    else:
        v = var.get(key)
    if v is None:
        return float(base.get(key, math.nan))
    return float(np.max(np.asarray(v, dtype=float)))


def _kept(r: Mapping[str, Any]) -> bool:
    return r["envelope_violation"] is None and r["diverged"] is None


def varied_dimensions(rows: Mapping[str, list[dict[str, Any]]],
                      base: Mapping[str, float] | None = None) -> list[str]:
    """The variation fields (and ``gains.<name>``) that take more than one value in the runs
    of a sweep, in the order of :data:`DIMENSIONS`, gains last."""
    base = base or {}
    keys = list(DIMENSIONS)
    gains = sorted({f"gains.{g}" for rs in rows.values() for r in rs
                    for g in r["variation"].get("gains", {})})
    out = []
    for key in keys + gains:
        values = np.array([_variation_value(r, key, base) for rs in rows.values() for r in rs])
        values = values[np.isfinite(values)]
        if values.size and np.unique(values).size > 1:
            out.append(key)
    return out


def _rate_curve(x: np.ndarray, kept: np.ndarray, bins: int = 8
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kept rate per bin of x (quantile bins; one bin per value if x takes few values)."""
    values = np.unique(x)
    if values.size <= bins:
        rate = np.array([kept[x == v].mean() for v in values])
        count = np.array([(x == v).sum() for v in values])
        return values, rate, count
    edges = np.unique(np.quantile(x, np.linspace(0, 1, bins + 1)))
    which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    centres = 0.5 * (edges[:-1] + edges[1:])
    rate = np.array([kept[which == i].mean() if np.any(which == i) else np.nan
                     for i in range(len(centres))])
    count = np.array([(which == i).sum() for i in range(len(centres))])
    return centres, rate, count


def _sweep_axes(ax, rows: Mapping[str, list[dict[str, Any]]], key: str,
                base: Mapping[str, float]) -> None:
    label, logx = DIMENSIONS.get(key, (key.replace("gains.", "gain "), False))
    positive = []
    values: set[float] = set()
    for i, (ctrl, rs) in enumerate(rows.items()):
        x = np.array([_variation_value(r, key, base) for r in rs])
        kept = np.array([_kept(r) for r in rs], dtype=float)
        ok = np.isfinite(x)
        if np.unique(x[ok]).size < 2:
            continue  # this controller's runs do not vary along this dimension
        c, rate, _ = _rate_curve(x[ok], kept[ok])
        st = style_of(ctrl)
        # Later controllers thinner and on top: curves that coincide stay visible.
        ax.plot(c, rate, "o-" if not st.dashed else "o--", color=st.color, label=ctrl,
                lw=max(2.6 - 0.7 * i, 1.0), ms=max(8.0 - 2.0 * i, 3.5), zorder=2 + i)
        positive += [v for v in x[ok] if v > 0]
        values |= set(np.unique(x[ok]).tolist())
    if logx and positive:
        ax.set_xscale("symlog", linthresh=min(positive))
    elif 0 < len(values) <= 4:
        ax.set_xticks(sorted(values))
    ax.set_xlabel(label)
    ax.set_ylabel("envelope kept (fraction of runs)")
    ax.set_ylim(-0.03, 1.03)
    ax.grid(alpha=0.3)


def plot_sweep(rows: Mapping[str, list[dict[str, Any]]], out_dir: str | Path | None = None,
               title: str = "", base: Mapping[str, float] | None = None) -> list[Plot]:
    """For each dimension the sweep varied (:func:`varied_dimensions`), the fraction of runs
    that kept the envelope against it, per controller (``kept_vs_<dimension>.png``), then
    all of them in one figure (``kept_by_dimension.png``).

    Args:
        rows: Per controller, the rows of :func:`cdm_arm.runs.batch.simulate_batch`.
        out_dir: Folder to write the PNGs to (``None``: figures only).
        title: Sweep name for the titles.
        base: The scenario's value of a dimension a variation leaves unset
            (``disturbance_amplitude``, ``disturbance_omega``).
    """
    out = _out(out_dir)
    base = dict(base or {})
    dims = varied_dimensions(rows, base)
    plots = []
    for key in dims:
        fig = new_figure(6.5, 4)
        ax = fig.subplots()
        _sweep_axes(ax, rows, key, base)
        ax.legend(fontsize=8)
        ax.set_title(mpl_escape(f"{title}: envelope kept vs {key.replace('_', ' ')}"),
                     fontsize=10)
        plots.append(_emit(fig, f"kept_vs_{key.replace('.', '_')}.png", out, dpi=120))
    if dims:
        cols = min(len(dims), 3)
        nrows = math.ceil(len(dims) / cols)
        fig = new_figure(4.6 * cols, 3.3 * nrows + 0.6)
        axes = fig.subplots(nrows, cols, squeeze=False).ravel()
        for ax, key in zip(axes, dims, strict=False):
            _sweep_axes(ax, rows, key, base)
        for ax in axes[len(dims):]:
            ax.set_visible(False)
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncols=max(len(labels), 1))
        fig.suptitle(mpl_escape(f"{title}: envelope kept, per varied dimension") if title else
                     "envelope kept, per varied dimension")
        plots.append(_emit(fig, "kept_by_dimension.png", out, dpi=110))
    return plots
