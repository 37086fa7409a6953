"""The web viewer (issue 4): the page in a real headless Chromium, and its input errors.

The browser tests need Debian's Chromium (CI: ``apt-get install chromium``); playwright drives
it through ``executable_path``, nothing is downloaded. They are skipped only when no Chromium
is installed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import re
import shutil
import socket
import subprocess
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("viser")
pytest.importorskip("playwright")

from cdm_arm import CdmArmError, DefaultTransmissionWarning, load_arm  # noqa: E402
from cdm_arm.experiment.scenario import load_scenario, run_scenario  # noqa: E402
from viewer import ViewerError, load_runs  # noqa: E402
from viewer.app import start_viewer  # noqa: E402
from viewer.data import urdf_configuration  # noqa: E402
from viewer.plots import MAX_POINTS, TimeGrid, build_plots  # noqa: E402
from viewer.scene import usage_color, usage_of  # noqa: E402
from viewer.screenshot import (  # noqa: E402
    canvas_png,
    colourful_pixels,
    find_chromium,
    png_pixels,
    save_screenshot,
    viewer_session,
)

from .conftest import ARM_2DOF, ROOT  # noqa: E402

ARTIFACTS = ROOT / "tests" / "artifacts"
SKIP_NO_CHROMIUM = "needs Debian's chromium (apt-get install chromium)"


# ---------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 2 s AST-MFTSM run of the paper's 2-DOF scenario (about a second to compute)."""
    scenario = dataclasses.replace(load_scenario(ROOT / "benchmarks" / "paper_2dof.toml"),
                                   duration=2.0)
    out = tmp_path_factory.mktemp("viewer") / "astmftsm"
    run_scenario(scenario, "astmftsm", progress=False).save(out)
    return out


@pytest.fixture()
def chromium() -> str:
    exe = find_chromium()
    if exe is None:
        pytest.skip(SKIP_NO_CHROMIUM)
    return exe


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def listening_addresses(port: int) -> list[str]:
    """Local addresses (hex, as in /proc/net/tcp*) of the sockets listening on ``port``."""
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            addr, hex_port = fields[1].rsplit(":", 1)
            if int(hex_port, 16) == port and fields[3] == "0A":  # 0A: LISTEN
                out.append(addr)
    return out


def wait_until(cond: Callable[[], bool], message: str, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, message
        time.sleep(0.02)


def copy_run(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def edit_metrics(run: Path, **meta: object) -> None:
    path = run / "metrics.json"
    m = json.loads(path.read_text())
    m["meta"].update(meta)
    path.write_text(json.dumps(m))


# ---------------------------------------------------------------------- the page
def test_page_in_chromium(run_dir: Path, chromium: str) -> None:
    """The page in headless Chromium: 3D scene rendered, controls, plots and metrics there,
    playback moves the clock and the arm; the screenshot is saved by the README's code path
    (viewer_session + save_screenshot, i.e. take_screenshot), on 127.0.0.1 only."""
    port = free_port()
    with viewer_session([run_dir], at_time=0.4, port=port, chromium=chromium,
                        settle_s=1.0, max_fps=10) as (app, page):
        assert app.port == port and app.url == f"http://127.0.0.1:{port}"
        if Path("/proc/net/tcp").exists():  # listening on the loopback address only
            assert listening_addresses(port) == ["0100007F"]
        out = save_screenshot(page, ARTIFACTS / "viewer.png")
        shot = png_pixels(out.read_bytes())
        assert shot.shape == (1000, 1600, 3)

        # The scene rendered: a canvas that is not blank and shows the coloured arm.
        before = png_pixels(canvas_png(page))
        assert before.astype(float).var() > 50, "3D canvas is blank"
        assert colourful_pixels(before) > 500, "no arm in the 3D canvas"

        # Playback controls, plots and metrics are on the page.
        play = page.get_by_role("button", name="Play")
        assert play.is_visible()
        for label in ("Speed", "Time [s]", "Loop", "Arm shows run"):
            assert page.get_by_text(label, exact=True).first.is_visible(), label
        titles = page.locator(".u-title").all_inner_texts()
        for joint in ("shoulder", "elbow"):
            assert f"e(t): {joint} [rad]" in titles
            assert f"τ_m(t): {joint} [N·m]" in titles
        metrics = json.loads((run_dir / "metrics.json").read_text())
        page.get_by_role("tab", name="Metrics").click()
        page.get_by_text("rms_error").first.wait_for(timeout=30_000)
        body = page.locator("body").inner_text()
        assert "rms_error" in body and f"{metrics['rms_error'][0]:.4g}" in body
        page.get_by_role("tab", name="Plots").click()

        clock = page.get_by_text(re.compile(r"^t = \d+\.\d{3} s$")).first
        assert clock.inner_text() == "t = 0.400 s"

        # Loop off, play: the clock runs to the end of the run and playback stops there.
        page.get_by_label("Loop").uncheck()
        wait_until(lambda: not app.loop, "the Loop checkbox did not reach the server")
        play.click()
        wait_until(lambda: app.time >= 2.0 - 1e-9 and not app.playing,
                   "playback did not run to the end of the run")
        page.get_by_role("button", name="Play").wait_for(timeout=30_000)
        page.get_by_text("t = 2.000 s", exact=True).wait_for(timeout=30_000)

        def moved() -> bool:  # the last pose rendered (a loaded machine draws it late)
            after = png_pixels(canvas_png(page))
            changed = np.abs(after.astype(int) - before.astype(int)).max(axis=2) > 30
            return int(changed.sum()) > 200

        wait_until(moved, "the arm did not move on the canvas", timeout=60.0)


# ---------------------------------------------------------------------- bad input
def test_not_a_run_folder(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(ViewerError, match="not a run folder") as info:
        start_viewer([tmp_path], port=free_port())
    assert str(tmp_path) in str(info.value)
    with pytest.raises(ViewerError, match="no such folder"):
        load_runs([tmp_path / "nope"])
    assert issubclass(ViewerError, CdmArmError)


def test_run_missing_a_file(run_dir: Path, tmp_path: Path) -> None:
    bad = copy_run(run_dir, tmp_path / "run")
    (bad / "trajectory.npz").unlink()
    with pytest.raises(ViewerError, match="missing") as info:
        load_runs([bad])
    assert str(bad / "trajectory.npz") in str(info.value)


@pytest.mark.parametrize("keep", [0.5, 0.02])
def test_truncated_trajectory(run_dir: Path, tmp_path: Path, keep: float) -> None:
    bad = copy_run(run_dir, tmp_path / "run")
    npz = bad / "trajectory.npz"
    data = npz.read_bytes()
    npz.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(ViewerError, match="truncated or corrupt") as info:
        start_viewer([bad], port=free_port())
    assert str(npz) in str(info.value)
    assert "\n" not in str(info.value)


def test_inconsistent_shapes(run_dir: Path, tmp_path: Path) -> None:
    bad = copy_run(run_dir, tmp_path / "run")
    with np.load(bad / "trajectory.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["tau_m"] = arrays["tau_m"][:-3]
    np.savez(bad / "trajectory.npz", **arrays)
    with pytest.raises(ViewerError, match=r"array 'tau_m' has shape \(\d+, 2\), expected"):
        load_runs([bad])


def test_run_of_another_arm(run_dir: Path, tmp_path: Path) -> None:
    """A 2-DOF run whose meta.arm names the UR5: its joints are not the UR5's."""
    bad = copy_run(run_dir, tmp_path / "run")
    edit_metrics(bad, arm="ur5")
    with pytest.raises(ViewerError, match="do not match the joints") as info:
        start_viewer([bad], port=free_port())
    assert "shoulder_pan_joint" in str(info.value) and str(bad) in str(info.value)


def test_runs_of_different_arms(run_dir: Path, tmp_path: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultTransmissionWarning)
        ur5 = load_arm("ur5")
    other = tmp_path / "ur5_run"
    other.mkdir()
    n, k = ur5.n_joints, 5
    zeros = np.zeros((k, n))
    np.savez(other / "trajectory.npz", t=np.arange(k) * 0.1, q=zeros, dq=zeros, q_ref=zeros,
             dq_ref=zeros, e=zeros, tau_m=zeros, tau_d=zeros, env_low=zeros + 0.1,
             env_high=zeros + 0.1, S=zeros, k1=zeros, joint_names=np.array(ur5.joint_names))
    (other / "metrics.json").write_text(json.dumps(
        {"controller": "tdc", "joint_names": list(ur5.joint_names), "meta": {"arm": "ur5"}}))
    assert len(load_runs([other])[0]) == 1  # fine on its own
    with pytest.raises(ViewerError, match="runs of different arms cannot share a page"):
        load_runs([run_dir, other])


def test_compare_folder_opens_every_run(run_dir: Path, tmp_path: Path) -> None:
    compare = tmp_path / "compare"
    for name in ("astmftsm", "tdc"):
        copy_run(run_dir, compare / name)
    (compare / "report.md").write_text("# report\n")
    runs, arm = load_runs([compare])
    assert [r.label for r in runs] == ["astmftsm", "tdc"]
    assert arm.joint_names == ("shoulder", "elbow")


def test_compare_page_switches_run(run_dir: Path, tmp_path: Path) -> None:
    """A compare folder on one page: the dropdown picks the run that drives the arm; a run
    that left its envelope gets a marker on that joint's error plot."""
    compare = tmp_path / "compare"
    copy_run(run_dir, compare / "astmftsm")
    other = copy_run(run_dir, compare / "tdc")
    m = json.loads((other / "metrics.json").read_text())
    m["envelope_violation"] = {"joint": "elbow", "t": 1.5, "error": 0.02, "bound": 0.019}
    (other / "metrics.json").write_text(json.dumps(m))
    app = start_viewer([compare], port=free_port())
    try:
        assert [r.label for r in app.runs] == ["astmftsm", "tdc"]
        assert app.driver.label == "astmftsm"
        app.select_run("tdc")
        assert app.driver.label == "tdc"
        with pytest.raises(ViewerError, match="no run 'nope'"):
            app.select_run("nope")
    finally:
        app.stop()
    runs, _ = load_runs([compare])
    err, _ = build_plots(runs, TimeGrid(runs))
    labels = [[c.get("label") for c in p.config] for p in err]
    assert "violation (tdc)" in labels[1] and "violation (tdc)" not in labels[0]
    marker = err[1].series[labels[1].index("violation (tdc)") - 1]
    assert np.nanmax(marker) == pytest.approx(0.02) and np.isfinite(marker).sum() == 1


@contextlib.contextmanager
def busy_port() -> Iterator[int]:
    """A port on 127.0.0.1 that something else is listening on."""
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        yield busy.getsockname()[1]


def test_busy_port(run_dir: Path) -> None:
    with busy_port() as port:
        with pytest.raises(ViewerError, match=f"^port {port} on 127.0.0.1 is already in use"):
            start_viewer([run_dir], host="127.0.0.1", port=port)


def test_port_moved_by_viser_is_refused(run_dir: Path, monkeypatch: pytest.MonkeyPatch
                                        ) -> None:
    """Second guard: if the pre-check misses a busy port, viser moves to the next port;
    that is refused too and the server stopped."""
    import viewer.app

    monkeypatch.setattr(viewer.app, "check_port_free", lambda host, port: None)
    with busy_port() as port:
        with pytest.raises(ViewerError, match=f"port {port} on 127.0.0.1 is already in use"):
            start_viewer([run_dir], host="127.0.0.1", port=port)
    assert listening_addresses(port + 1) == []


def test_cli_one_line_errors(run_dir: Path, tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = subprocess.run([sys.executable, "-m", "cdm_arm.cli", "view", str(empty)],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "not a run folder" in lines[0] and str(empty) in lines[0]

    with busy_port() as port:
        proc = subprocess.run([sys.executable, "-m", "cdm_arm.cli", "view", str(run_dir),
                               "--port", str(port)], capture_output=True, text=True,
                              timeout=60, cwd=ROOT)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines == [f"cdm-arm: error: port {port} on 127.0.0.1 is already in use"], proc.stderr


def test_cli_serves_until_ctrl_c(run_dir: Path) -> None:
    """`cdm-arm view` prints the address, serves the page, and stops on Ctrl-C.

    Waits on readiness (the printed line, then a page answer), each with a deadline that a
    loaded 2-core machine meets (importing pinocchio and viser alone takes seconds there)."""
    import signal
    import urllib.error
    import urllib.request

    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "cdm_arm.cli", "view", str(run_dir),
                             "--port", str(port)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # returns at the first line, or at exit ("")
        assert line.startswith(f"viewer: http://127.0.0.1:{port}"), (line, proc.poll())
        body = b""

        def answered() -> bool:
            nonlocal body
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=30) as resp:
                    body = resp.read(2000) if resp.status == 200 else b""
            except (urllib.error.URLError, ConnectionError, TimeoutError):
                return False
            return bool(body)

        wait_until(answered, "the viewer did not answer on its port", timeout=120)
        assert b"<html" in body.lower()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)  # returns as soon as the process exits
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130
    assert "Traceback" not in err, err
    assert listening_addresses(port) == []


def test_missing_mesh_warns_and_serves(run_dir: Path, tmp_path: Path,
                                       caplog: pytest.LogCaptureFixture) -> None:
    urdf = tmp_path / "arm_with_mesh.urdf"
    text = ARM_2DOF.read_text().replace(
        '<link name="tool">',
        '<link name="tool"><visual><geometry><mesh filename="package://nowhere/meshes/'
        'missing_tool.stl"/></geometry></visual>', 1)
    urdf.write_text(text)
    shutil.copy(ARM_2DOF.with_name("cable_arm_2dof.transmission.toml"),
                tmp_path / "arm_with_mesh.transmission.toml")
    run = copy_run(run_dir, tmp_path / "run")
    edit_metrics(run, arm=str(urdf))
    with caplog.at_level("WARNING", logger="viewer"):
        app = start_viewer([run], port=free_port())
    try:
        assert any("mesh file not found" in r.getMessage() and "missing_tool.stl" in
                   r.getMessage() for r in caplog.records)
    finally:
        app.stop()


# ---------------------------------------------------------------------- pieces
@pytest.mark.parametrize("arm_name", ["arm2", "ur5", "panda"])
def test_joints_mapped_by_name(arm_name: str, request: pytest.FixtureRequest) -> None:
    """The URDF drawn with yourdfpy, posed from a q in Pinocchio's order, puts the end
    effector where Pinocchio does (also for the Panda and its finger joints)."""
    import yourdfpy

    arm = request.getfixturevalue(arm_name)
    model = yourdfpy.URDF.load(str(arm.urdf_path), load_meshes=False, build_scene_graph=True)
    rng = np.random.default_rng(4)
    lo = np.maximum(arm.lower_limits, -2.5)
    hi = np.minimum(arm.upper_limits, 2.5)
    for _ in range(3):
        q = rng.uniform(lo, hi)
        model.update_cfg(urdf_configuration(model, arm.joint_names, q))
        p_urdf = model.get_transform(arm.ee_frame)[:3, 3]
        np.testing.assert_allclose(p_urdf, arm.end_effector_position(q), atol=1e-6)


def test_envelope_usage_colours() -> None:
    u = usage_of(np.array([0.05, -0.05, 0.2, 0.0, 0.1]), np.array([0.1, 0.1, 0.1, 0.1, np.inf]),
                 np.array([0.1, 0.2, 0.1, 0.1, np.inf]))
    np.testing.assert_allclose(u[:4], [0.5, 0.5, 1.0, 0.0])
    assert np.isnan(u[4])  # unconstrained
    g, r = usage_color(0.0), usage_color(1.0)
    assert g[1] > 200 and g[0] < 80 and r[0] > 200 and r[1] < 80
    assert usage_color(float("nan")) == (160, 160, 160)


def test_plot_series_downsampled(run_dir: Path) -> None:
    runs, _ = load_runs([run_dir])
    run = runs[0]
    long = dataclasses.replace(run, t=np.linspace(0, 20, 20001), **{
        k: np.repeat(getattr(run, k), 11, axis=0)[:20001]
        for k in ("q", "q_ref", "e", "tau_m", "env_low", "env_high")})
    grid = TimeGrid([long, run])
    err, tau = build_plots([long, run], grid)
    assert len(err) == len(tau) == 2
    data = err[0].data_at(3.0)
    assert len(data[0]) <= MAX_POINTS + 3
    assert all(len(s) == len(data[0]) for s in data)
    assert np.all(np.diff(data[0]) >= 0)  # time axis sorted, cursor inside
    # The decimated torque keeps the extremes of the raw samples.
    raw = long.tau_m[:, 0]
    np.testing.assert_allclose(np.nanmax(tau[0].series[0]), raw.max())
    np.testing.assert_allclose(np.nanmin(tau[0].series[0]), raw.min())


# ---------------------------------------------------------------------- many clients
def _playback_rate(app, seconds: float = 1.5) -> float:
    """Simulated seconds advanced per wall second while playing (speed 1, loop on)."""
    app.set_time(0.0)
    app.play()
    time.sleep(0.2)  # a first frame drawn while playing
    t0, w0 = app.clock()
    time.sleep(seconds)
    t1, w1 = app.clock()  # clock values with the wall time they were drawn at: a slow
    app.pause()           # frame on a loaded machine does not count as a slow clock
    span = t1 - t0 if t1 >= t0 else t1 + (app.duration - t0)  # one wrap at most (loop)
    return span / (w1 - w0)


class WireClient:
    """A viser client at the protocol level: the websocket a browser tab opens (same
    subprotocol, so the server takes it for a tab and sends it every message), read and
    discarded by a thread. Four real tabs cost ~45 s of CPU in software WebGL on this 2-core
    machine; the server's work per client is the same for this one."""

    def __init__(self, url: str) -> None:
        import threading

        import viser
        from websockets.sync.client import connect

        self.ws = connect(url.replace("http://", "ws://"), open_timeout=120,
                          subprotocols=[f"viser-v{viser.__version__}"], max_size=None)
        self.received = 0
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        from websockets.exceptions import ConnectionClosed

        try:
            for _ in self.ws:
                self.received += 1
        except (ConnectionClosed, OSError):
            pass

    def close(self) -> None:
        self.ws.close()
        self._thread.join(timeout=10)


def test_many_tabs_and_a_disconnect(run_dir: Path, chromium: str) -> None:
    """Four clients on one server (a real browser tab and three at the protocol level) do not
    slow the playback clock; clients leaving mid-playback do not stop the server, and the
    browser tab keeps receiving the clock; a new client can connect after."""
    from playwright.sync_api import sync_playwright

    from viewer.screenshot import CHROMIUM_ARGS, cap_frames_script

    def connect(page) -> None:  # the GUI is there: the client is connected to the server
        page.goto(app.url, wait_until="domcontentloaded", timeout=120_000)
        page.get_by_role("button", name="Play").or_(
            page.get_by_role("button", name="Pause")).first.wait_for(timeout=120_000)

    port = free_port()
    app = start_viewer([run_dir], host="127.0.0.1", port=port)
    clients: list[WireClient] = []
    try:
        app.set_speed(1.0)
        app.set_loop(True)
        alone = _playback_rate(app)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            try:
                tab = browser.new_page(viewport={"width": 640, "height": 480})
                tab.add_init_script(cap_frames_script(10))  # software WebGL: spare a core
                connect(tab)
                clients = [WireClient(app.url) for _ in range(3)]
                wait_until(lambda: all(c.received > 0 for c in clients),
                           "a protocol-level client got no message", timeout=120)
                crowded = _playback_rate(app)
                assert crowded > 0.8 * alone, (alone, crowded)
                assert 0.8 < alone < 1.2, alone  # and the clock is real time at speed 1
                before = [c.received for c in clients]
                app.play()
                wait_until(lambda: all(c.received > b for c, b in zip(clients, before,
                                                                       strict=True)),
                           "the clients stopped receiving while playing", timeout=60)
                for c in clients:
                    c.close()  # clients leave mid-playback
                clients = []
                time.sleep(1.0)
                assert app.playing
                clock = tab.get_by_text(re.compile(r"^t = \d+\.\d{3} s$")).first
                first = clock.inner_text()
                wait_until(lambda: clock.inner_text() != first,
                           "the remaining tab stopped receiving the clock", timeout=60)
                late = WireClient(app.url)  # a new client can connect and is served
                clients = [late]
                wait_until(lambda: late.received > 0, "a late client got no message",
                           timeout=120)
            finally:
                for c in clients:
                    c.close()
                browser.close()
        time.sleep(0.5)
        assert app.playing  # every client gone: the server and its clock go on
    finally:
        app.stop()


def test_show_serves_results_in_memory(run_dir: Path) -> None:
    """viewer.show.show: in-memory results (no folder written) on one page, labelled."""
    from cdm_arm import SimulationResult
    from viewer.show import show

    result = SimulationResult.load(run_dir)
    app = show({"mine": result, "again": result}, port=0)
    try:
        assert [r.label for r in app.runs] == ["mine", "again"]
        assert app.runs[0].metrics["rms_error"] == result.metrics()["rms_error"]
        app.set_time(1.0)
        assert app.time == pytest.approx(1.0)
    finally:
        app.stop()
    app = show(run_dir, port=0)  # a folder works too
    app.stop()
    assert [r.label for r in app.runs] == ["astmftsm"]


def test_envelope_drawn_once_for_runs_of_different_lengths(run_dir: Path) -> None:
    """Runs that end at different times share one envelope band (one legend entry)."""
    runs, _ = load_runs([run_dir])
    run = runs[0]
    short = dataclasses.replace(run, label="short", metrics=dict(run.metrics, controller="tdc"),
                                **{k: getattr(run, k)[: len(run.t) // 3] for k in (
                                    "t", "q", "q_ref", "e", "tau_m", "env_low", "env_high")})
    err, _ = build_plots([short, run], TimeGrid([short, run]))
    for p in err:
        labels = [c.get("label") for c in p.config]
        assert labels.count("Ω_H") == 1 and labels.count("−Ω_L") == 1, labels
        band = p.series[labels.index("Ω_H") - 1]
        assert np.isfinite(band).all()  # the longer run's envelope, to its end


def test_viewer_colours_are_the_figures(run_dir: Path) -> None:
    """One colour per controller: the viewer's lines use cdm_arm.runs.palette, as the PNGs."""
    from cdm_arm.runs.palette import CONTROLLER_COLORS
    from viewer.plots import run_styles

    runs, _ = load_runs([run_dir])
    run = runs[0]
    page = [dataclasses.replace(run, label=c, metrics=dict(run.metrics, controller=c))
            for c in ("tdc", "astmftsm", "nftsm")]
    assert [c for c, _ in run_styles(page)] == [CONTROLLER_COLORS[c] for c in
                                                 ("tdc", "astmftsm", "nftsm")]
    err, tau = build_plots(page, TimeGrid(page))
    assert [c["stroke"] for c in tau[0].config[1:4]] == [c for c, _ in run_styles(page)]
    twice = run_styles([page[0], dataclasses.replace(page[0], label="tdc (2)")])
    assert twice[0][0] == twice[1][0] and twice[0][1] != twice[1][1]  # dashed apart


def test_usage_table_follows_the_clock(run_dir: Path) -> None:
    """While playing, the envelope-usage table shows the sample of the clock's time (it
    lagged by up to a second when it was throttled with the plots)."""
    app = start_viewer([run_dir], port=free_port())
    try:
        app.play()
        for _ in range(5):
            time.sleep(0.15)
            with app._lock:  # noqa: SLF001 - one consistent frame
                clock = float(re.search(r"t = (\d+\.\d+) s", app._time_md.content)[1])
                usage = float(re.search(r"sample t = (\d+\.\d+) s", app._usage_md.content)[1])
            assert abs(clock - usage) <= 0.0015, (clock, usage)
    finally:
        app.stop()


def test_ghost_is_a_shell_around_the_arm(arm2) -> None:
    """The ghost's meshes are pushed out along their normals (no z-fighting with the arm
    where they coincide); the arm's own model is not touched."""
    from viewer.data import load_visual_urdf
    from viewer.scene import inflated

    urdf = load_visual_urdf(arm2)
    before = {k: np.array(g.vertices) for k, g in urdf.scene.geometry.items()}
    ghost = inflated(urdf, 0.004)
    for name, geom in ghost.scene.geometry.items():
        np.testing.assert_array_equal(urdf.scene.geometry[name].vertices, before[name])
        lo, hi = geom.bounds
        lo0, hi0 = urdf.scene.geometry[name].bounds
        growth = (hi - lo) - (hi0 - lo0)  # 2 d per axis along a face normal, 2 d/√3 at a corner
        assert np.all(growth > 2 * 0.004 / np.sqrt(3) - 1e-9) and np.all(growth < 0.008 + 1e-9)


def test_a_diverged_ghost_does_not_flatten_the_good_run(run_dir: Path) -> None:
    """After a failed run, its ghost (±4e4 N·m) must not set the axes: the y ranges come from
    the current run alone, the ghost is clipped by the axis. A current run that diverged sets
    its range from its percentiles, not from its blow-up."""
    runs, _ = load_runs([run_dir])
    good = runs[0]
    bad_tau = good.tau_m.copy()
    bad_tau[-5:] = 4e4  # the last samples of a run that diverged (it stops at the blow-up)
    bad_e = good.e.copy()
    bad_e[-5:] = 3.0
    ghost = dataclasses.replace(good, label="astmftsm (previous)", tau_m=bad_tau, e=bad_e,
                                ghost=True, metrics=dict(good.metrics, diverged="tau_m"))
    page = [good, ghost]
    err, tau = build_plots(page, TimeGrid(page))
    alone_err, alone_tau = build_plots([good], TimeGrid([good]))
    for j in range(len(good.joint_names)):
        assert tau[j].y_range == alone_tau[j].y_range
        assert err[j].y_range == alone_err[j].y_range
        assert err[j].y_range_linear == alone_err[j].y_range_linear
        assert tau[j].y_range[1] < 1e3
    current = dataclasses.replace(ghost, ghost=False, label="astmftsm")
    _, tau = build_plots([current], TimeGrid([current]))
    assert tau[0].y_range[1] < 1e3  # the percentiles of the samples before the blow-up
