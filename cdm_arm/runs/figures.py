"""The figures of runs, comparisons and sweeps (matplotlib, no screen needed).

Every plotting function returns its figures (:class:`Plot`: the matplotlib ``Figure`` and,
when an output folder is given, the PNG written), so a notebook can show them without files.
The figures are built without pyplot (no backend is switched, no global figure kept).
Colours come from :mod:`cdm_arm.runs.palette`: one per controller, the same in the viewer.

Compare figures follow the paper's layout, per joint j (1-based), controllers overlaid:
``fig{3j-2}_tracking_<joint>.png``, ``fig{3j-1}_error_<joint>.png`` (with the envelope band),
``fig{3j}_torque_<joint>.png`` (``<joint>``: the joint name's slug,
:func:`cdm_arm.names.unique_slugs`: a name is never a path); plus ``error_envelope.png``
(every joint, a grid that grows with
the number of joints). Sweep plots: ``kept_vs_<dimension>.png`` for each dimension the sweep
actually varied, and ``kept_by_dimension.png`` with all of them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..names import mpl_escape, unique_slugs
from ..simulation.result import SimulationResult
from .palette import style_of

__all__ = ["Plot", "plot_run", "plot_compare", "plot_error_envelope", "plot_sweep",
           "varied_dimensions", "joint_grid", "new_figure", "save_figure", "SWEEP_PLOT_NAMES",
           "compare_figure_names", "sweep_plot_names"]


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
    from ..atomic import atomic_open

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


def _band(ax, r: SimulationResult, j: int) -> None:
    lo, hi = r.env_low[:, j], r.env_high[:, j]
    if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)):
        ax.fill_between(r.t, -lo, hi, color="0.85", label="envelope (−Ω_L, Ω_H)")
        ax.plot(r.t, hi, color="0.5", lw=0.8)
        ax.plot(r.t, -lo, color="0.5", lw=0.8)


def _violation_marker(ax, r: SimulationResult, j: int) -> None:
    v = r.violation
    if v is not None and v.joint == r.joint_names[j]:
        ax.plot([v.t], [v.error], "kx", ms=9, mew=2, label=f"violation t={v.t:.3f} s")


def _error_scale(results: Sequence[SimulationResult], j: int, factor: float) -> float:
    return max(max(float(np.abs(r.e[:, j]).max()) for r in results) * factor, 1e-6)


def plot_run(r: SimulationResult, out_dir: str | Path | None = None) -> list[Plot]:
    """tracking, error and torque of one run (``tracking.png``, ``error.png``,
    ``torque.png`` when ``out_dir`` is given); one panel per joint, in a grid for many."""
    out = _out(out_dir)
    n = len(r.joint_names)
    rows, cols = joint_grid(n)
    plots = []
    for kind in ("tracking", "error", "torque"):
        fig = new_figure(6.5 * cols, 2.1 * rows + 0.7)
        axes = fig.subplots(rows, cols, sharex=True, squeeze=False).ravel()
        for j, ax in enumerate(axes):
            if j >= n:
                ax.set_visible(False)
                continue
            name = mpl_escape(r.joint_names[j])
            if kind == "tracking":
                ax.plot(r.t, np.degrees(r.q_ref[:, j]), "k--", lw=1, label="q_d")
                ax.plot(r.t, np.degrees(r.q[:, j]), **_line_kw(r.controller, 1.2) | {
                    "label": "q"})
                ax.set_ylabel(f"{name} [deg]")
            elif kind == "error":
                _band(ax, r, j)
                ax.plot(r.t, r.e[:, j], **_line_kw(r.controller) | {"label": "e = q − q_d"})
                _violation_marker(ax, r, j)
                scale = _error_scale([r], j, 3.0)
                ax.set_ylim(-scale, scale)
                ax.set_ylabel(f"{name} e [rad]")
            else:
                ax.plot(r.t, r.tau_m[:, j], **_line_kw(r.controller, 0.8) | {"label": "τ_m"})
                ax.set_ylabel(f"{name} τ_m [N·m]")
            ax.grid(alpha=0.3)
            if j >= n - cols:  # the lowest panel of its column (the grid may have a gap)
                ax.set_xlabel("t [s]")
                ax.xaxis.set_tick_params(labelbottom=True)
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside upper right", ncols=len(labels), fontsize=8)
        fig.suptitle(mpl_escape(f"{r.controller}: {kind}"))
        plots.append(_emit(fig, f"{kind}.png", out))
    return plots


def plot_compare(results: Mapping[str, SimulationResult],
                 out_dir: str | Path | None = None) -> list[Plot]:
    """The paper-layout figures (see the module docstring) with every controller overlaid."""
    out = _out(out_dir)
    first = next(iter(results.values()))
    names = first.joint_names
    runs = list(results.values())
    files = compare_figure_names(names)
    plots = []
    for j, joint in enumerate(names):
        for offset, kind in enumerate(("tracking", "error", "torque")):
            fig = new_figure(8, 3.6)
            ax = fig.subplots()
            if kind == "tracking":
                ax.plot(first.t, np.degrees(first.q_ref[:, j]), "k--", lw=1.2, label="q_d")
            if kind == "error":
                _band(ax, first, j)
            for ctrl, r in results.items():
                if kind == "tracking":
                    ax.plot(r.t, np.degrees(r.q[:, j]), **_line_kw(ctrl))
                    ax.set_ylabel("q [deg]")
                elif kind == "error":
                    ax.plot(r.t, r.e[:, j], **_line_kw(ctrl))
                    _violation_marker(ax, r, j)
                    ax.set_ylabel("e [rad]")
                else:
                    ax.plot(r.t, r.tau_m[:, j], **_line_kw(ctrl, 0.8))
                    ax.set_ylabel("τ_m [N·m]")
            if kind == "error":
                scale = _error_scale(runs, j, 3.0)
                ax.set_ylim(-scale, scale)
            ax.set_xlabel("t [s]")
            ax.grid(alpha=0.3)
            ax.legend(loc="upper right", fontsize=8)
            number = 3 * j + offset + 1
            ax.set_title(mpl_escape(f"Fig. {number}: {kind}, joint '{joint}'"))
            plots.append(_emit(fig, files[number - 1], out))
    plots.append(plot_error_envelope(results, out))
    return plots


def plot_error_envelope(results: Mapping[str, SimulationResult],
                        out_dir: str | Path | None = None) -> Plot:
    """``error_envelope.png``: every joint's error with its envelope, controllers overlaid;
    per joint two panels (the full band and a zoom on the errors), joints in a grid of up to
    two joints per row."""
    out = _out(out_dir)
    first = next(iter(results.values()))
    names = first.joint_names
    runs = list(results.values())
    rows, jcols = joint_grid(len(names))
    fig = new_figure(4.2 * 2 * jcols, 2.5 * rows + 0.8)
    axes = fig.subplots(rows, 2 * jcols, squeeze=False)
    for j in range(rows * jcols):
        r_, c_ = divmod(j, jcols)
        full, zoom = axes[r_, 2 * c_], axes[r_, 2 * c_ + 1]
        if j >= len(names):
            full.set_visible(False)
            zoom.set_visible(False)
            continue
        joint = mpl_escape(names[j])
        for ax, is_zoom in ((full, False), (zoom, True)):
            _band(ax, first, j)
            for ctrl, r in results.items():
                ax.plot(r.t, r.e[:, j], **_line_kw(ctrl))
                _violation_marker(ax, r, j)
            if is_zoom:
                scale = _error_scale(runs, j, 1.3)
                ax.set_ylim(-scale, scale)
                ax.set_title(f"{joint}: zoom on the errors", fontsize=10)
            else:
                ax.set_title(f"{joint}: error and envelope", fontsize=10)
                ax.set_ylabel("e [rad]")
            ax.grid(alpha=0.3)
            if r_ == rows - 1 or j + jcols >= len(names):
                ax.set_xlabel("t [s]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    seen = dict(zip(labels, handles, strict=True))
    fig.legend(list(seen.values()), list(seen), loc="outside upper center",
               ncols=min(len(seen), 6), fontsize=9)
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
