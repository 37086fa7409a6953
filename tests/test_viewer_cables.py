"""The viewer on runs through a cable routing (issue 26): cables drawn over the joints they
cross, coloured by tension (grey while slack), and the tension table of the shown sample."""

from __future__ import annotations

import socket
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("viser")

from cdm_arm.experiment.scenario import load_scenario  # noqa: E402
from cdm_arm.simulation.cable_loop import simulate_cables  # noqa: E402
from viewer import load_runs  # noqa: E402
from viewer.app import start_viewer  # noqa: E402
from viewer.cables import SLACK_COLOR, cable_segments, tension_text  # noqa: E402
from viewer.scene import tension_colors  # noqa: E402

from .conftest import ROOT  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def slack_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 3-joint n+1 arm under a load its bounds cannot hold: c4 goes slack."""
    sc = load_scenario(ROOT / "benchmarks" / "cables_3dof_n1.toml")
    i = sc.simulation_inputs("tdc")
    heavy = lambda t: np.array([0.0, 0.0, 80.0]) * (t > 0.05)  # noqa: E731
    r = simulate_cables(i["arm"], i["controller"], i["reference"], None, 0.2, 1e-3, heavy)
    assert r.cables is not None and r.cables.slack[:, 3].any()
    out = tmp_path_factory.mktemp("cables") / "tdc"
    r.save(out)
    return out


def test_cable_segments_follow_the_chain() -> None:
    joints = np.array([[0, 0, 0.5], [0.3, 0, 0.5], [0.55, 0, 0.5]], float)
    end = np.array([0.7, 0, 0.5])
    R = np.array([[0.06, 0.03, 0.02], [-0.06, 0.03, 0.0], [0.0, 0.0, -0.02]])
    segs, owner = cable_segments(joints, end, R, size=1.0)
    # cable 0 crosses all 3 joints: base -> j2 -> j3 -> end (3 segments); cable 1 ends after
    # j2 (2 segments: to j3's origin); cable 2 crosses j3 only but runs from the base (3)
    assert list(np.bincount(owner)) == [3, 2, 3]
    assert np.allclose(segs[owner == 0][-1, 1, [0, 2]], end[[0, 2]])
    assert len({round(float(s[0, 0, 1]), 6) for s in (segs[owner == j] for j in range(3))}) == 3


def test_tension_colours_and_table() -> None:
    rgb = tension_colors(np.array([0.0, 1000.0, 50.0, 10.0]), np.array([1000.0, 1000.0,
                                                                        np.inf, 100.0]),
                         np.array([False, False, False, True]))
    assert tuple(rgb[3]) == SLACK_COLOR
    assert rgb[0][1] > rgb[0][0] and rgb[1][0] > rgb[1][1]  # green at 0, red at the bound


def test_viewer_draws_a_routed_run(slack_run: Path) -> None:
    runs, _arm = load_runs([slack_run])
    view = runs[0].cables
    assert view is not None and view.names == ("c1", "c2", "c3", "c4")
    k = int(np.flatnonzero(view.slack[:, 3])[0])
    assert "**slack**" in tension_text(view, k).splitlines()[5]
    app = start_viewer([slack_run], port=free_port())
    try:
        t_slack = float(runs[0].t[k])
        app.set_time(t_slack)
        with app._lock:  # noqa: SLF001 - one consistent frame
            lines = app._cable_lines  # noqa: SLF001
            assert lines is not None and lines.visible
            colors = np.asarray(lines.colors)
            assert (colors == np.array(SLACK_COLOR, np.uint8)).all(axis=-1).any()
            assert "| c4 |" in app._usage_md.content  # noqa: SLF001
        app.set_time(0.0)
        with app._lock:  # noqa: SLF001
            assert not (np.asarray(app._cable_lines.colors)  # noqa: SLF001
                        == np.array(SLACK_COLOR, np.uint8)).all(axis=-1).any()
    finally:
        app.stop()


def test_tension_plots_with_their_bounds(slack_run: Path) -> None:
    from viewer.plots import TimeGrid, build_tension_plots

    runs, _arm = load_runs([slack_run])
    specs = build_tension_plots(runs, TimeGrid(runs))
    assert [s.title for s in specs] == [f"tension: c{i} [N]" for i in range(1, 5)]
    labels = [c["label"] for c in specs[3].config]
    assert labels == ["t [s]", "tdc", "t_min", "t_max", "now"]
    assert specs[3].y_range[0] <= 0.0 and specs[3].y_range[1] >= 1500.0
    app = start_viewer([slack_run], port=free_port())
    try:
        with app._lock:  # noqa: SLF001
            assert len(app._ten_handles) == 4  # noqa: SLF001
        app.set_runs(runs)
        with app._lock:  # noqa: SLF001
            assert len(app._ten_handles) == 4  # noqa: SLF001
    finally:
        app.stop()
