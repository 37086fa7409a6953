"""The viewer's panels: the GUI (playback controls, run picker, plot options), the per-joint
plots of e(t) with its band and of τ_m(t), and the Metrics tab (:func:`metrics_markdown`);
the methods that build and update them are :class:`PanelsMixin`'s.
"""

from __future__ import annotations

import html
import math
from typing import Any

import viser

from cdm_arm.names import md_escape
from viewer.data import Run
from viewer.plots import PlotSpec

__all__ = ["PanelsMixin", "metrics_markdown"]

#: uPlot padding [px] (top, right, bottom, left): room for the top and last tick labels.
PLOT_PADDING = (14, 18, 0, 0)


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    if isinstance(v, dict) and {"joint", "t"} <= set(v):
        # Short enough for the panel: the error's size is in the max_abs_error rows.
        return f"**{md_escape(v['joint'])}**, t = {_fmt(v.get('t'))} s"
    return md_escape(v)


_SCALARS = (
    ("controller", ""), ("completed", ""), ("envelope_violation", ""), ("diverged", ""),
    ("simulated_time_s", "s"), ("samples", ""), ("dt", "s"), ("duration", "s"),
    ("convergence_threshold", "rad"), ("wall_time_s", "s"), ("real_time_factor", ""),
)


_PER_JOINT = (
    ("rms_error", "rad"), ("max_abs_error", "rad"), ("final_abs_error", "rad"),
    ("convergence_time", "s"), ("envelope_min_margin", "rad"), ("rms_torque", "N·m"),
    ("peak_torque", "N·m"), ("torque_variation", "N·m/s"),
)


def metrics_markdown(runs: list[Run]) -> str:
    """The runs' metrics.json as markdown tables (4 significant digits); every label, joint
    name and text value escaped (:func:`cdm_arm.names.md_escape`)."""
    head = "| metric | " + " | ".join(md_escape(r.label) for r in runs) + " |\n"
    sep = "|---|" + "---|" * len(runs) + "\n"
    rows = []
    for key, unit in _SCALARS:
        if not any(key in r.metrics for r in runs):
            continue
        name = f"{key} [{unit}]" if unit else key
        rows.append(f"| {name} | " + " | ".join(_fmt(r.metrics.get(key)) for r in runs) + " |")
    out = [head + sep + "\n".join(rows)]
    names = runs[0].joint_names
    for key, unit in _PER_JOINT:
        if not any(isinstance(r.metrics.get(key), list) for r in runs):
            continue
        lines = [f"**{key}** [{unit}]\n",
                 "| joint | " + " | ".join(md_escape(r.label) for r in runs) + " |",
                 "|---|" + "---|" * len(runs)]
        for j, joint in enumerate(names):
            cells = []
            for r in runs:
                vals = r.metrics.get(key)
                cells.append(_fmt(vals[j]) if isinstance(vals, list) and j < len(vals) else "–")
            lines.append(f"| {md_escape(joint)} | " + " | ".join(cells) + " |")
        out.append("\n".join(lines))
    return "\n\n".join(out)


class PanelsMixin:
    """The GUI, plots and metrics of :class:`~viewer.app.ViewerApp` (a mixin: it reads the app's
    runs, server and handles)."""

    def _build_gui(self) -> None:
        gui = self.ui.gui
        runs = self.runs
        gui.main_panel.dock_left()
        gui.main_panel.set_width(370)
        gui.add_markdown(self._header_text(runs))
        partial = [r for r in runs if r.partial is not None]
        if partial:  # the reasons come from files: escaped
            gui.add_markdown("**PARTIAL** (the command did not finish): " + "; ".join(
                f"{html.escape(r.label)}: {html.escape(str(r.partial))}" for r in partial))
        with gui.add_folder("Playback"):
            self._play_btn = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self._time_md = gui.add_markdown(self._time_text(self._t))
            step = 0.001 if self.duration <= 60 else 0.01
            self._slider = gui.add_slider("Time [s]", min=self.t0, max=max(self.t1, self.t0
                                          + step), step=step, initial_value=self.t0)
            self._speed_slider = gui.add_slider(
                "Speed", min=0.1, max=10.0, step=0.1, initial_value=1.0,
                marks=((0.1, "0.1x"), (2.0, "2x"), (5.0, "5x"), (10.0, "10x")))
            self._loop_cb = gui.add_checkbox("Loop", initial_value=True)
            self._driver_dd = gui.add_dropdown(
                "Arm shows run", options=tuple(r.label for r in runs),
                initial_value=runs[0].label)
        with gui.add_folder("Display"):
            self._ghost_cb = gui.add_checkbox("Reference ghost q_ref(t)", initial_value=True)
            self._paths_cb = gui.add_checkbox("End-effector paths", initial_value=True)
            self._usage_cb = gui.add_checkbox("Envelope usage spheres", initial_value=True)
            self._log_cb = gui.add_checkbox("Error axis log-like (asinh)", initial_value=True)
            gui.add_markdown(
                "Orange: end-effector path, blue: reference path, translucent blue arm: "
                "reference q_ref(t). Spheres: share of its envelope each joint uses now "
                "(green inside, red at the bound, grey unconstrained).")
        with gui.add_folder("Envelope usage now"):
            self._usage_md = gui.add_markdown("")

        panel = gui.add_panel()
        with panel.add_tab("Plots", viser.Icon.CHART_LINE):
            with gui.add_folder("Tracking error e(t) and envelope −Ω_L…Ω_H"):
                self._err_handles = [self._add_plot(s, log_like=True) for s in self._err_specs]
            with gui.add_folder("Motor torque τ_m(t)"):
                self._tau_handles = [self._add_plot(s) for s in self._tau_specs]
            self._ten_folder, self._ten_handles = None, []
            if self._ten_specs:  # runs through a cable routing
                with gui.add_folder("Cable tensions and their bounds") as folder:
                    self._ten_folder = folder
                    self._ten_handles = [self._add_plot(s) for s in self._ten_specs]
        with panel.add_tab("Metrics", viser.Icon.TABLE):
            self._metrics_md = gui.add_markdown(self._metrics_text(runs))
        panel.dock_right()
        panel.set_width(480)
        self._panel = panel

        self._play_btn.on_click(lambda _: self.toggle_play())
        self._slider.on_update(self._on_slider)
        self._speed_slider.on_update(lambda _: self.set_speed(self._speed_slider.value))
        self._loop_cb.on_update(lambda _: self.set_loop(bool(self._loop_cb.value)))
        self._driver_dd.on_update(
            lambda _: None if self._replacing else self.select_run(self._driver_dd.value))
        self._ghost_cb.on_update(lambda _: self._set_ghost(bool(self._ghost_cb.value)))
        self._paths_cb.on_update(lambda _: self._update_visibility())
        self._usage_cb.on_update(lambda _: self._update_visibility())
        self._log_cb.on_update(lambda _: self._set_log_like(bool(self._log_cb.value)))

    @staticmethod
    def _metrics_text(runs: list[Run]) -> str:
        # A scroll box: tables of many runs scroll sideways instead of being cut; a number
        # is never wrapped mid-token (nowrap), the smaller font fits two runs in the panel.
        return ("<div style='overflow-x: auto; font-size: 0.78em; white-space: nowrap'>\n\n"
                f"{metrics_markdown(runs)}\n\n</div>")

    def _add_plot(self, spec: PlotSpec, log_like: bool = False) -> Any:
        return self.ui.gui.add_uplot(
            spec.data_at(self._t), tuple(spec.config), title=spec.title,
            bands=tuple(spec.bands) or None, scales=spec.scales(log_like),
            axes=spec.axes(log_like),
            legend={"show": True, "live": False}, cursor={"drag": {"x": True, "y": False}},
            height=190, padding=PLOT_PADDING)

    # ------------------------------------------------------------------ controls
    def _time_text(self, t: float) -> str:
        return f"**t = {t:.3f} s** / {self.t1:.3f} s"

    def _on_slider(self, _: Any) -> None:
        if self._quiet:
            return
        self.set_time(float(self._slider.value))

    def _set_log_like(self, on: bool) -> None:
        with self._lock:
            self._log_like = on
            for h, s in zip(self._err_handles, self._err_specs, strict=True):
                h.scales = s.scales(on)
                h.axes = s.axes(on)

    def _update_visibility(self) -> None:
        show_paths = bool(self._paths_cb.value)
        for r, handles in enumerate(self._paths):
            for h in handles:
                if h is not None:
                    h.visible = show_paths and r == self._driver
        for s in self._spheres:
            s.visible = bool(self._usage_cb.value)
