"""The web viewer: a viser page showing one or several runs of one arm.

* the arm in 3D (its URDF, posed from the run's q(t)), a translucent ghost at q_ref(t), and
  the end-effector paths of both;
* a sphere at each joint coloured by how much of its envelope the joint uses now (green far
  inside, red at the bound, grey for an unconstrained joint);
* playback (play/pause, speed 0.1x-10x, time slider, loop) on one clock for every run; a
  dropdown picks the run that drives the arm;
* per joint, the error e(t) with its band −Ω_L…Ω_H and the motor torque τ_m(t) of every run,
  with a cursor at the current time and a marker where a run left its envelope;
* the metrics of the runs (the numbers of their metrics.json), in the Metrics tab.

This module holds the app (its clock, playback and run selection) and the server; the scene
is :mod:`viewer.scene`, the GUI, plots and metrics :mod:`viewer.panels`.

:func:`start_viewer` builds the page and returns at once (tests, scripts); :func:`serve`
blocks until Ctrl-C (``cdm-arm view``). Every input problem is a :class:`ViewerError`
raised before the server starts.
"""

from __future__ import annotations

import contextlib
import errno
import io
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import viser

from viewer import connection_log
from viewer.data import Run, ViewerError, actuated_index, load_runs, load_visual_urdf
from viewer.panels import PanelsMixin
from viewer.plots import TimeGrid, build_plots, build_tension_plots
from viewer.scene import SceneMixin, usage_of

__all__ = ["ViewerApp", "start_viewer", "serve", "check_port_free"]

#: Playback frame rate [1/s] and the shortest period of plot-cursor updates while playing [s].
FPS = 30.0
PLOT_PERIOD = 0.25
#: Delay [s] of the scene's update after the plots' in :meth:`ViewerApp.set_runs`.
SCENE_DELAY = 0.1


def check_port_free(host: str, port: int) -> None:
    """Raise :class:`ViewerError` unless (host, port) can be listened on.

    The socket is bound without SO_REUSEADDR, so a port with a listener on any matching
    address counts as busy. On POSIX a failure is re-checked with SO_REUSEADDR (the option
    the server itself binds with): that succeeds when the port only holds closed connections
    in TIME_WAIT (a viewer just restarted), which are no obstacle."""
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ViewerError(f"port must be an integer in 0..65535, got {port!r}")
    try:
        infos = socket.getaddrinfo(host, port, socket.AF_UNSPEC, socket.SOCK_STREAM, 0,
                                   socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError) as exc:
        raise ViewerError(f"cannot listen on host {host!r}: {exc}") from exc
    for family, type_, proto, _, addr in infos:
        for reuse in (0, 1):
            sock = socket.socket(family, type_, proto)
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, reuse)
                if family == socket.AF_INET6 and hasattr(socket, "IPV6_V6ONLY"):
                    sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
                sock.bind(addr)
                break
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    if reuse == 0 and sys.platform != "win32" and port != 0:
                        continue
                    raise ViewerError(f"port {port} on {host} is already in use") from exc
                if exc.errno == errno.EADDRNOTAVAIL:
                    raise ViewerError(f"cannot listen on {host}: not an address of this "
                                      "machine") from exc
                raise ViewerError(f"cannot listen on {host} port {port}: {exc}") from exc
            finally:
                sock.close()


def _url(host: str, port: int) -> str:
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}"


def _start_server(host: str, port: int) -> viser.ViserServer:
    check_port_free(host, port)
    connection_log.install()  # a dropped connection: one line, not a 30-line traceback
    banner = io.StringIO()
    try:
        with contextlib.redirect_stdout(banner):  # viser's own banner; we print ours
            server = viser.ViserServer(host=host, port=port, label="cdm_arm viewer",
                                       verbose=False)
    except OSError as exc:
        raise ViewerError(f"cannot listen on {host} port {port}: {exc}") from exc
    actual = server.get_port()
    if port != 0 and actual != port:
        server.stop()
        raise ViewerError(f"port {port} on {host} is already in use (the server moved to "
                          f"{actual}; refused)")
    return server


# ---------------------------------------------------------------------- the page
class ViewerApp(SceneMixin, PanelsMixin):
    """A running viewer page. Build it with :func:`start_viewer`.

    Attributes:
        server: The viser server.
        runs: The runs shown, in page order.
        arm: Their arm.
        host, port, url: Where the page is served.
        duration: Length of the shared clock [s] (the longest run).
    """

    def __init__(self, server: viser.ViserServer, runs: list[Run], urdf: Any,
                 host: str, client: viser.ClientHandle | None = None) -> None:
        self.server = server
        #: Where the scene and GUI are drawn: every client (the server), or one client's
        #: page only (``client``: a page of its own per browser tab, as ``cdm-arm tune``).
        self.ui: viser.ViserServer | viser.ClientHandle = server if client is None else client
        self._client = client
        self.runs = runs
        arm = runs[0].arm
        assert arm is not None
        self.arm = arm
        self.host = host
        self.port = server.get_port()
        self.url = _url(host, self.port)
        self._urdf = urdf
        self._cfg_index = actuated_index(urdf, tuple(arm.joint_names), Path(arm.urdf_path))
        self._cfg_size = len(urdf.actuated_joint_names)
        self._pin_data = arm.model.createData()
        self.t0 = float(min(r.t[0] for r in runs))
        self.t1 = float(max(r.t[-1] for r in runs))
        self.duration = self.t1 - self.t0

        self._lock = threading.RLock()
        self._t = self.t0
        self._t_drawn = time.monotonic()
        self._playing = False
        self._speed = 1.0
        self._loop = True
        self._driver = 0
        self._log_like = True
        self._quiet = False  # set while the loop moves the slider itself
        self._replacing = False  # set while set_runs changes the run dropdown
        self._path_cache: dict[tuple, np.ndarray] = {}
        self._scene_timer: threading.Timer | None = None
        self._last_plot = 0.0
        self._stop = threading.Event()

        self._grid = TimeGrid(runs)
        self._err_specs, self._tau_specs = build_plots(runs, self._grid)
        self._ten_specs = build_tension_plots(runs, self._grid)
        # Plot cursors while playing: every PLOT_PERIOD, slower when the plots hold much data.
        floats = sum(len(s.x) * (len(s.series) + 2)
                     for s in self._err_specs + self._tau_specs + self._ten_specs)
        self._plot_period = float(np.clip(floats / 400_000.0, PLOT_PERIOD, 1.0))
        self._ee = [(arm.end_effector_path(r.q[self._path_rows(r)]),
                     arm.end_effector_path(r.q_ref[self._path_rows(r)])) for r in runs]

        with self.ui.atomic():
            self._build_scene()
            self._build_gui()
        self._render(self._t, force_plots=True)
        self._thread = threading.Thread(target=self._run_loop, name="viewer-playback",
                                        daemon=True)
        self._thread.start()


    def set_speed(self, speed: float) -> None:
        """Playback speed: 0.1 to 10 times real time, in steps of 0.1 (the slider's)."""
        self._speed = round(min(max(float(speed), 0.1), 10.0), 1)
        if abs(float(self._speed_slider.value) - self._speed) > 1e-9:
            self._speed_slider.value = self._speed

    def set_loop(self, on: bool) -> None:
        """Restart at the beginning after the end (else stop there)."""
        self._loop = bool(on)
        if bool(self._loop_cb.value) != self._loop:
            self._loop_cb.value = self._loop

    def select_run(self, label: str) -> None:
        """Let the run ``label`` drive the 3D arm, its ghost, paths and usage spheres."""
        labels = [r.label for r in self.runs]
        if label not in labels:
            raise ViewerError(f"no run {label!r} on this page; runs: {labels}")
        with self._lock:
            self._driver = labels.index(label)
            if self._driver_dd.value != label:
                self._driver_dd.value = label
            self._update_visibility()
            self._render(self._t, force_plots=True)

    def set_runs(self, runs: list[Run], driver: str | None = None,
                 then: Callable[[], None] | None = None) -> None:
        """Show ``runs`` (of the page's arm) instead of the page's runs: plots, metrics,
        paths and the run list are replaced, the clock keeps its time (clamped to the new
        runs); ``driver`` (a label) drives the arm, else the current driver's label if it
        is still there, else the first run.

        The plots and tables go out first, on their own (the browser applies a GUI-only
        batch at once, a scene change waits for a frame of the software-rendered scene);
        ``then`` is called after them, before the scene (paths, arm) is updated."""
        labels = [r.label for r in runs]
        with self._lock:
            old = self.runs[self._driver].label
            pick = driver if driver in labels else old if old in labels else labels[0]
            self.runs = runs
            self.t0 = float(min(r.t[0] for r in runs))
            self.t1 = float(max(r.t[-1] for r in runs))
            self.duration = self.t1 - self.t0
            self._grid = TimeGrid(runs)
            self._err_specs, self._tau_specs = build_plots(runs, self._grid)
            self._ten_specs = build_tension_plots(runs, self._grid)
            self._driver = labels.index(pick)
            t = float(min(max(self._t, self.t0), self.t1))
            with self.ui.atomic():
                for h, s, log in [(h, s, self._log_like) for h, s in
                                  zip(self._err_handles, self._err_specs, strict=True)] + [
                        (h, s, False) for h, s in
                        zip(self._tau_handles, self._tau_specs, strict=True)]:
                    # Only what changed: new options rebuild the chart in the browser,
                    # new data only redraws it.
                    for prop, value in (("series", tuple(s.config)),
                                        ("bands", tuple(s.bands) or None),
                                        ("scales", s.scales(log)), ("axes", s.axes(log))):
                        if getattr(h, prop) != value:
                            setattr(h, prop, value)
                    h.data = s.data_at(t)
                self._replace_tension_plots()
                self._last_plot = time.monotonic()
                self._metrics_md.content = self._metrics_text(runs)
                self._replacing = True  # the dropdown's callback would draw the scene now
                try:
                    self._driver_dd.options = tuple(labels)
                    self._driver_dd.value = pick
                finally:
                    self._replacing = False
                self._slider.max = max(self.t1, self.t0 + float(self._slider.step))
            if then is not None:
                then()
            self.ui.flush()
            # The scene a little later, so that the browser gets the plots as a batch of
            # their own (one that also holds a scene change waits for a 3D frame).
            if self._scene_timer is not None:
                self._scene_timer.cancel()
            self._scene_timer = threading.Timer(SCENE_DELAY, self._update_scene)
            self._scene_timer.daemon = True
            self._scene_timer.start()

    def _replace_tension_plots(self) -> None:
        """The cable-tension plots of the new runs in their folder (a page opened without
        routed runs has no such folder, and shows none)."""
        for h in self._ten_handles:
            h.remove()
        self._ten_handles = []
        if self._ten_folder is not None:
            with self._ten_folder:
                self._ten_handles = [self._add_plot(s) for s in self._ten_specs]

    @property
    def scene_pending(self) -> bool:
        """A scene update of :meth:`set_runs` is still to be sent."""
        timer = self._scene_timer
        return timer is not None and timer.is_alive()

    @property
    def driver(self) -> Run:
        """The run that drives the 3D arm."""
        return self.runs[self._driver]


    def toggle_play(self) -> None:
        """Play if paused, pause if playing."""
        self.pause() if self._playing else self.play()

    def play(self) -> None:
        """Start playback (from the beginning if the clock is at the end)."""
        with self._lock:
            if self._t >= self.t1 - 1e-12:
                self._t = self.t0
            self._playing = True
            self._play_btn.label = "Pause"
            self._play_btn.icon = viser.Icon.PLAYER_PAUSE

    def pause(self) -> None:
        """Stop playback where it is."""
        with self._lock:
            self._playing = False
            self._play_btn.label = "Play"
            self._play_btn.icon = viser.Icon.PLAYER_PLAY
            self._render(self._t, force_plots=True)

    @property
    def playing(self) -> bool:
        """Playback is running."""
        return self._playing

    @property
    def loop(self) -> bool:
        """Playback restarts at the beginning after the end (else it stops there)."""
        return self._loop

    @property
    def speed(self) -> float:
        """Playback speed (0.1 to 10 times real time)."""
        return self._speed

    @property
    def time(self) -> float:
        """Current time of the shared clock [s]."""
        return self._t

    def clock(self) -> tuple[float, float]:
        """(shared clock [s], the monotonic wall time [s] at which it was last drawn): a
        playback rate measured from these pairs does not depend on how long a frame takes
        to draw on a loaded machine."""
        with self._lock:
            return self._t, self._t_drawn

    def set_time(self, t: float) -> None:
        """Move the shared clock to ``t`` [s] (clamped to the runs)."""
        with self._lock:
            self._render(float(min(max(t, self.t0), self.t1)),
                         force_plots=not self._playing)

    # ------------------------------------------------------------------ rendering
    def _render(self, t: float, force_plots: bool) -> None:
        """Pose the arms and spheres and write the clock and the usage table at ``t`` (every
        frame); the plots' cursors at most every PLOT_PERIOD while playing (at once when
        ``force_plots``)."""
        with self._lock:
            self._t = t
            self._t_drawn = time.monotonic()
            run = self.runs[self._driver]
            k = run.index_at(t)
            q, q_ref = run.q[k], run.q_ref[k]
            usage = usage_of(run.e[k], run.env_low[k], run.env_high[k])
            now = time.monotonic()
            slow = force_plots or now - self._last_plot >= self._plot_period
            with self.ui.atomic():
                self._quiet = True
                try:
                    self._slider.value = round(t, 3) if self.duration <= 60 else round(t, 2)
                finally:
                    self._quiet = False
                self._time_md.content = self._time_text(t)
                self._viser_ghost.update_cfg(self._cfg(q_ref))
                self._viser_arm.update_cfg(self._cfg(q))
                self._update_spheres(q, usage)
                self._update_cables(run, q, k)
                # Every frame, like the clock: the table shows the sample the arm shows.
                self._usage_md.content = self._usage_text(run, k, usage)
            if slow:
                self._last_plot = now
                for h, s in zip(self._err_handles + self._tau_handles,
                                self._err_specs + self._tau_specs, strict=True):
                    h.data = s.data_at(t)
                for h, s in zip(self._ten_handles, self._ten_specs, strict=False):
                    h.data = s.data_at(t)

    def _run_loop(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(1.0 / FPS):
            now = time.monotonic()
            dt, last = now - last, now
            if not self._playing:
                continue
            try:
                with self._lock:
                    if not self._playing:
                        continue
                    t = self._t + dt * self._speed
                    if t > self.t1:
                        if self._loop and self.duration > 0:
                            t = self.t0 + (t - self.t1) % self.duration
                        else:
                            self._render(self.t1, force_plots=True)
                            self.pause()
                            continue
                    self._render(t, force_plots=False)
            except Exception as exc:  # a closed server while stopping, or a bug: log it
                if self._stop.is_set():
                    return
                print(f"viewer: playback error: {type(exc).__name__}: {exc}", file=sys.stderr)
                time.sleep(0.5)

    # ------------------------------------------------------------------ lifecycle
    def stop(self) -> None:
        """Stop playback and the server (a page drawn for one client: its playback only)."""
        if self._stop.is_set():
            return
        self._stop.set()
        if self._scene_timer is not None:
            self._scene_timer.cancel()
        self._thread.join(timeout=2.0)
        if self._client is None:
            self.server.stop()

    def __enter__(self) -> ViewerApp:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_viewer(dirs: Sequence[str | Path], host: str = "127.0.0.1", port: int = 8080,
                 package_dirs: Sequence[str | Path] = ()) -> ViewerApp:
    """Check the runs, then serve their page on ``host``:``port`` and return at once.

    Args:
        dirs: Run folders or compare folders (a compare folder opens all its runs), or
            in-memory results (``SimulationResult``, or ``(label, result)`` pairs).
        host: Address to listen on (default 127.0.0.1: this machine only).
        port: Port; a busy port is an error, never silently replaced (0: any free port).
        package_dirs: Folders where ``package://`` meshes are looked up first.

    Raises:
        ViewerError: not a run folder, unreadable or inconsistent files, a run of another
            arm than its meta.arm, runs of different arms, or a busy port; before the server
            starts.
    """
    runs, arm = load_runs(list(dirs))
    urdf = load_visual_urdf(arm, package_dirs)
    actuated_index(urdf, tuple(arm.joint_names), Path(arm.urdf_path))
    server = _start_server(host, port)
    try:
        return ViewerApp(server, runs, urdf, host)
    except BaseException:
        server.stop()
        raise


def serve(dirs: Sequence[str | Path], host: str = "127.0.0.1", port: int = 8080,
          package_dirs: Sequence[str | Path] = ()) -> None:
    """Serve the page of ``dirs`` until Ctrl-C (which propagates, after the server stops)."""
    app = start_viewer(dirs, host=host, port=port, package_dirs=package_dirs)
    where = " (all interfaces)" if host in ("0.0.0.0", "::", "") else ""
    print(f"viewer: {app.url}{where} - {len(app.runs)} run(s) of {app.arm.name}; "
          "Ctrl-C to stop", flush=True)
    try:
        while True:
            time.sleep(0.5)
    finally:
        app.stop()
