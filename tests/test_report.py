"""Figures and reports (issue 15): claims only where the scenario asks for them, figures that
fit n joints, one colour per controller, sweep plots per varied dimension, figures returned."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import to_hex
from matplotlib.figure import Figure

from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.runs.figures import (
    Plot,
    plot_compare,
    plot_error_envelope,
    plot_run,
    plot_sweep,
    varied_dimensions,
)
from cdm_arm.runs.palette import CONTROLLER_COLORS, EXTRA_COLORS, color_of, style_of
from cdm_arm.runs.report import write_report
from cdm_arm.simulation.result import SimulationResult

from .conftest import ROOT


def synthetic(controller: str, n: int, samples: int = 400, scale: float = 1e-3,
              seed: int = 0) -> SimulationResult:
    """A complete run of n joints with smooth made-up arrays (no simulation)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 4.0, samples)
    phase = rng.uniform(0, 2 * np.pi, n)
    e = scale * np.sin(3 * t[:, None] + phase) * np.exp(-t[:, None])
    q_ref = 0.5 * np.sin(t[:, None] / 2 + phase)
    ones = np.ones((samples, n))
    return SimulationResult(
        t=t, q=q_ref + e, dq=np.gradient(q_ref + e, t, axis=0), q_ref=q_ref,
        dq_ref=np.gradient(q_ref, t, axis=0), e=e, tau_m=np.cos(t[:, None] + phase),
        tau_d=0.5 * np.cos(5 * t[:, None]) * ones, env_low=0.01 * ones, env_high=0.02 * ones,
        S=0 * ones, k1=0 * ones, joint_names=tuple(f"joint_{j + 1}" for j in range(n)),
        controller=controller, duration=float(t[-1]), dt=float(t[1] - t[0]))


def cut(r: SimulationResult, k: int) -> SimulationResult:
    """The run stopped after k samples (as a run that diverged)."""
    arrays = {f.name: getattr(r, f.name)[:k] for f in dataclasses.fields(r)
              if isinstance(getattr(r, f.name), np.ndarray)}
    return dataclasses.replace(r, **arrays, diverged="q of joint_1 diverged")


def line_colors(fig: Figure) -> set[str]:
    return {to_hex(line.get_color()) for ax in fig.axes for line in ax.get_lines()}


def test_palette_one_colour_per_controller() -> None:
    assert len(set(CONTROLLER_COLORS.values())) == len(CONTROLLER_COLORS)
    from cdm_arm.control import CONTROLLERS

    assert set(CONTROLLER_COLORS) == set(CONTROLLERS)
    assert style_of("astmftsm_lpf") == dataclasses.replace(style_of("astmftsm"), dashed=True)
    assert style_of("astmftsm_robust_lpf").color == CONTROLLER_COLORS["astmftsm_robust"]
    assert not set(EXTRA_COLORS) & set(CONTROLLER_COLORS.values())
    assert color_of("my_law") == color_of("my_law") and color_of("my_law") not in \
        CONTROLLER_COLORS.values()


def test_plots_return_figures_and_use_the_palette(tmp_path: Path) -> None:
    results = {c: synthetic(c, 2, seed=i) for i, c in enumerate(CONTROLLER_COLORS)}
    plots = plot_compare(results)  # no folder: figures only
    assert all(isinstance(p, Plot) and isinstance(p.figure, Figure) and p.path is None
               for p in plots)
    assert [p.name for p in plots][-1] == "error_envelope.png"
    for p in plots:
        colours = line_colors(p.figure) - {"#000000", "#808080"}
        assert colours == set(CONTROLLER_COLORS.values()), (p.name, colours)
    run = plot_run(results["tdc"], tmp_path)
    assert [p.name for p in run] == ["tracking.png", "error.png", "torque.png"]
    assert all(p.path == tmp_path / p.name and p.path.is_file() for p in run)
    assert CONTROLLER_COLORS["tdc"] in line_colors(run[1].figure)


@pytest.mark.parametrize("n", [2, 7])
def test_figures_fit_n_joints(tmp_path: Path, n: int) -> None:
    """error_envelope.png and the run figures grow as a grid: every panel keeps a readable
    size and the image a reasonable aspect (7 joints in one row was 3630x715 px)."""
    from PIL import Image

    results = {c: synthetic(c, n, samples=200, seed=i) for i, c in enumerate(CONTROLLER_COLORS)}
    envelope = plot_error_envelope(results, tmp_path)
    with Image.open(envelope.path) as im:
        sizes = {"error_envelope.png": im.size}
    for p in plot_run(results["astmftsm"]):  # figures only: their size in pixels at 110 dpi
        sizes[p.name] = tuple(p.figure.get_size_inches() * 110)
    for name, (w, h) in sizes.items():
        assert w <= 2000 and h <= 2400, (name, w, h)
        assert 0.4 < w / h < 3.0, (name, w, h)
    fig = envelope.figure  # its layout was done when it was written
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert len(panels) == 2 * n
    width, height = fig.get_size_inches()
    for ax in panels:  # each panel at least 3 x 1.6 inches
        bbox = ax.get_position()
        assert bbox.width * width > 3.0 and bbox.height * height > 1.6


@pytest.fixture(scope="module")
def paper_like() -> dict[str, SimulationResult]:
    return {c: synthetic(c, 2, scale=s) for c, s in (("astmftsm", 1e-4), ("nftsm", 3e-4))}


def test_claims_only_when_asked(tmp_path: Path, paper_like: dict[str, SimulationResult]
                                ) -> None:
    plain = write_report(paper_like, tmp_path, "a UR10 run", 1e-4, t1=1.0).read_text()
    assert "claims" not in plain.lower()
    asked = write_report(paper_like, tmp_path, "paper", 1e-4, t1=1.0, claims=True).read_text()
    assert "## The paper's claims" in asked and "| yes |" in asked
    assert load_scenario(ROOT / "benchmarks" / "paper_2dof.toml").paper_claims
    assert not load_scenario(ROOT / "benchmarks" / "ur5_envelope.toml").paper_claims


def test_claims_fail_for_a_run_that_stopped(tmp_path: Path,
                                            paper_like: dict[str, SimulationResult]) -> None:
    """A baseline that died after 7 samples proves nothing: the comparisons do not hold."""
    stopped = dict(paper_like, nftsm=cut(paper_like["nftsm"], 7))
    text = write_report(stopped, tmp_path, "x", 1e-4, t1=1.0, claims=True).read_text()
    rows = [ln for ln in text.splitlines() if ln.startswith("| astmftsm has the smaller")]
    assert rows and "| **no** |" in rows[0] and "stopped at t =" in rows[0], rows


def sweep_rows(vary: dict[str, list[float]], runs: int = 12) -> dict[str, list[dict]]:
    rng = np.random.default_rng(1)
    out = {}
    for ctrl in ("astmftsm", "tdc"):
        rows = []
        for i in range(runs):
            variation = {"payload": 0.0, "noise_std": 0.0, "gains": {},
                         "disturbance_amplitude": None}
            variation.update({k: v[i % len(v)] for k, v in vary.items()})
            rows.append({"variation": variation, "diverged": None,
                         "envelope_violation": None if rng.random() < 0.7 else {"t": 1.0}})
        out[ctrl] = rows
    return out


def test_sweep_plots_follow_the_varied_dimensions(tmp_path: Path) -> None:
    rows = sweep_rows({"payload": list(np.linspace(0, 0.3, 12))})
    assert varied_dimensions(rows) == ["payload"]
    plots = plot_sweep(rows, tmp_path, "payload only")
    assert [p.name for p in plots] == ["kept_vs_payload.png", "kept_by_dimension.png"]
    assert sorted(f.name for f in tmp_path.iterdir()) == sorted(p.name for p in plots)
    for p in plots:
        assert line_colors(p.figure) == {CONTROLLER_COLORS["astmftsm"],
                                         CONTROLLER_COLORS["tdc"]}
    rows = sweep_rows({"stiffness_scale": [0.5, 1.0, 1.5], "noise_std": [0.0, 1e-5, 1e-4]})
    assert varied_dimensions(rows) == ["stiffness_scale", "noise_std"]
    # A dimension left unset takes the scenario's value (one value: not varied).
    assert varied_dimensions(sweep_rows({}), {"disturbance_amplitude": 0.5}) == []


def test_normalised_error_puts_every_bound_at_one() -> None:
    """ê = e/Ω_H above 0, e/Ω_L below: the envelope is −1 < ê < 1 whatever its shape; no
    envelope gives 0 (nothing to compare with)."""
    from cdm_arm.runs.figures import normalised_error

    e = np.array([0.02, -0.01, 0.005, -0.0025, 0.0, 0.3])
    low, high = np.full(6, 0.01), np.full(6, 0.02)
    np.testing.assert_allclose(normalised_error(e, low, high), [1, -1, 0.25, -0.25, 0, 15])
    assert np.all(normalised_error(e, np.full(6, np.inf), np.full(6, np.inf)) == 0)
    r = synthetic("astmftsm", 3)
    inside = r.inside_envelope()
    n = normalised_error(r.e, r.env_low, r.env_high)
    assert np.array_equal(inside, np.abs(n) < 1)  # the same test of the envelope


def test_error_figures_show_the_bound_and_draw_the_largest_first() -> None:
    """Each error figure has the normalised panel with the ±1 bound and the absolute panel
    with the band; the largest error is drawn behind (lowest zorder), so the smallest stays
    visible; every panel has a y label; the legend is the figure's (outside the axes)."""
    results = {"astmftsm": synthetic("astmftsm", 2, scale=1e-5, seed=1),
               "tdc": synthetic("tdc", 2, scale=1e-3, seed=2)}
    fig = next(p.figure for p in plot_compare(results) if p.name.startswith("fig2_error"))
    normal_ax, abs_ax = fig.axes
    bounds = sorted(y for line in normal_ax.get_lines() for y in set(line.get_ydata())
                    if line.get_color() == "k" and len(set(line.get_ydata())) == 1)
    assert bounds == [-1.0, 1.0]
    for ax in (normal_ax, abs_ax):
        assert ax.get_yscale() == "symlog" and ax.get_ylabel()
        z = {line.get_label(): line.get_zorder() for line in ax.get_lines()}
        assert z["tdc"] < z["astmftsm"]
        assert ax.get_legend() is None
    assert fig.legends, "the legend is the figure's, outside the data"


def test_violation_marker_has_a_legend_entry() -> None:
    from cdm_arm.runs.figures import VIOLATION_LABEL
    from cdm_arm.simulation.closed_loop import EnvelopeViolation

    r = synthetic("astmftsm", 2, scale=0.05)
    k = int(np.flatnonzero(~r.inside_envelope()[:, 1])[0])
    r = dataclasses.replace(r, violation=EnvelopeViolation("joint_2", float(r.t[k]),
                                                           float(r.e[k, 1]), 0.02))
    fig = plot_error_envelope({"astmftsm": r}).figure
    labels = [t.get_text() for legend in fig.legends for t in legend.get_texts()]
    assert VIOLATION_LABEL in labels


def test_envelope_kept_is_per_joint(tmp_path: Path) -> None:
    """A 4-joint run where only joint_4 leaves: the other joints read from their own margin,
    not "no" repeated on every joint."""
    from cdm_arm.runs.report import joint_verdict
    from cdm_arm.simulation.closed_loop import EnvelopeViolation

    r = synthetic("tdc", 4, scale=1e-3)
    e = r.e.copy()
    e[300:, 3] = 0.05  # joint_4 leaves at sample 300 and stays out; the run goes on
    r = dataclasses.replace(r, e=e, violation=EnvelopeViolation("joint_4", float(r.t[300]),
                                                                0.05, 0.02))
    assert [joint_verdict(r, j) for j in range(3)] == ["yes"] * 3
    assert joint_verdict(r, 3) == f"no: t = {r.t[300]:.3f} s"
    stopped = cut(r, 301)
    stopped = dataclasses.replace(stopped, diverged=None)
    assert joint_verdict(stopped, 0) == f"yes until t = {r.t[300]:.3f} s (stopped: joint_4 left)"
    text = write_report({"tdc": r}, tmp_path, "x", 1e-4).read_text()
    cells = [ln.split("|")[-2].strip() for ln in text.splitlines()
             if ln.startswith("| tdc | joint\\_")]  # names are markdown-escaped
    assert cells[:4] == ["yes", "yes", "yes", f"no: t = {r.t[300]:.3f} s"]  # the metrics table
