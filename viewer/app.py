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

:func:`start_viewer` builds the page and returns at once (tests, scripts); :func:`serve`
blocks until Ctrl-C (``cdm-arm view``). Every input problem is a :class:`ViewerError`
raised before the server starts.
"""

from __future__ import annotations

import colorsys
import contextlib
import copy
import errno
import io
import math
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import viser
from viser.extras import ViserUrdf

from viewer.data import Run, ViewerError, actuated_index, load_runs, load_visual_urdf
from viewer.plots import PlotSpec, TimeGrid, build_plots, run_styles

__all__ = ["ViewerApp", "start_viewer", "serve", "check_port_free", "usage_of", "usage_color",
           "inflated"]

#: Playback frame rate [1/s] and the shortest period of plot-cursor updates while playing [s].
FPS = 30.0
PLOT_PERIOD = 0.25
#: Delay [s] of the scene's update after the plots' in :meth:`ViewerApp.set_runs`.
SCENE_DELAY = 0.1
#: Points of each end-effector path drawn.
PATH_POINTS = 2000

GHOST_COLOR = (0.30, 0.62, 1.00, 0.35)
#: The ghost's surfaces sit this fraction of the arm's size outside the arm's (along the
#: vertex normals), so the two never z-fight where they coincide.
GHOST_INFLATE = 0.006
#: uPlot padding [px] (top, right, bottom, left): room for the top and last tick labels.
PLOT_PADDING = (14, 18, 0, 0)
PATH_COLOR = (255, 130, 0)
REF_PATH_COLOR = (40, 110, 255)
UNCONSTRAINED_COLOR = (160, 160, 160)


# ---------------------------------------------------------------------- helpers
def usage_of(e: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Envelope usage per joint: e/Ω_H if e >= 0 else −e/Ω_L, clamped to [0, 1]; NaN for an
    unconstrained (infinite) side."""
    e, low, high = (np.asarray(a, dtype=float) for a in (e, low, high))
    bound = np.where(e >= 0, high, low)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.abs(e) / bound
    u = np.where(np.isfinite(bound) & (bound > 0), u, np.where(bound <= 0, 1.0, np.nan))
    return np.where(np.isnan(u), np.nan, np.clip(u, 0.0, 1.0))


def usage_color(u: float) -> tuple[int, int, int]:
    """Green (0) through yellow to red (1); grey for NaN (unconstrained)."""
    if not math.isfinite(u):
        return UNCONSTRAINED_COLOR
    r, g, b = colorsys.hsv_to_rgb((1.0 - u) * 120.0 / 360.0, 0.85, 0.92)
    return (int(r * 255), int(g * 255), int(b * 255))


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
        return (f"**{v['joint']}** at t = {_fmt(v.get('t'))} s (e = {_fmt(v.get('error'))}, "
                f"bound {_fmt(v.get('bound'))})")
    return str(v).replace("|", "\\|")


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
    """The runs' metrics.json as markdown tables (4 significant digits)."""
    head = "| metric | " + " | ".join(r.label for r in runs) + " |\n"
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
        lines = [f"**{key}** [{unit}]\n", "| joint | " + " | ".join(r.label for r in runs) + " |",
                 "|---|" + "---|" * len(runs)]
        for j, joint in enumerate(names):
            cells = []
            for r in runs:
                vals = r.metrics.get(key)
                cells.append(_fmt(vals[j]) if isinstance(vals, list) and j < len(vals) else "–")
            lines.append(f"| {joint} | " + " | ".join(cells) + " |")
        out.append("\n".join(lines))
    return "\n\n".join(out)


def inflated(urdf: Any, distance: float) -> Any:
    """A copy of the yourdfpy model whose visual meshes are pushed ``distance`` [m] outward
    along their vertex normals: drawn translucent over the arm, it shows as a shell around
    it where the two coincide (instead of z-fighting with it)."""
    import trimesh

    if urdf.scene is None:
        return urdf
    # A shallow copy with its own scene (geometry and graph copied by trimesh) and its own
    # configuration: the ghost is posed independently of the arm.
    ghost = copy.copy(urdf)
    scene = urdf.scene.copy()
    ghost._scene = scene  # noqa: SLF001 - yourdfpy keeps the scene there
    ghost._cfg = np.array(urdf._cfg, copy=True)  # noqa: SLF001
    for name, geom in list(scene.geometry.items()):
        if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
            scene.geometry[name] = trimesh.Trimesh(
                vertices=geom.vertices + distance * geom.vertex_normals, faces=geom.faces,
                process=False)
    return ghost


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
class ViewerApp:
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
        # Plot cursors while playing: every PLOT_PERIOD, slower when the plots hold much data.
        floats = sum(len(s.x) * (len(s.series) + 2) for s in self._err_specs + self._tau_specs)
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

    # ------------------------------------------------------------------ building
    @staticmethod
    def _path_rows(run: Run) -> np.ndarray:
        n = len(run.t)
        return np.unique(np.linspace(0, n - 1, min(n, PATH_POINTS)).round().astype(int))

    def _cfg(self, q: np.ndarray) -> np.ndarray:
        cfg = np.zeros(self._cfg_size)
        cfg[self._cfg_index] = q
        return cfg

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        pts = [np.asarray(self._urdf.scene.bounds, dtype=float)] if (
            self._urdf.scene is not None and self._urdf.scene.bounds is not None) else []
        for act, ref in self._ee:
            pts += [act, ref]
        data = self._pin_data
        for r in self.runs:
            for k in (0, len(r.t) // 2, len(r.t) - 1):
                pin.forwardKinematics(self.arm.model, data, r.q[k])
                pts.append(np.array([data.oMi[j].translation for j in
                                     range(1, self.arm.model.njoints)]))
        allp = np.vstack([p.reshape(-1, 3) for p in pts])
        allp = allp[np.all(np.isfinite(allp), axis=1)]
        return allp.min(axis=0), allp.max(axis=0)

    def _build_scene(self) -> None:
        server = self.ui
        lo, hi = self._bounds()
        size = float(max(np.max(hi - lo), 0.3))
        self._size = size
        center = (lo + hi) / 2.0
        server.scene.set_up_direction("+z")
        cell = 10.0 ** math.floor(math.log10(size / 4.0))
        server.scene.add_grid("/grid", width=2.5 * size, height=2.5 * size, cell_size=cell,
                              section_size=cell * 5, position=(center[0], center[1], 0.0))
        camera = self.server.initial_camera if self._client is None else self._client.camera
        # Position first: a client's camera keeps its orientation when moved, so a look_at
        # set before would move with it.
        camera.position = tuple(center + size * np.array([0.45, -1.2, 0.45]))
        camera.look_at = tuple(center)
        if self._client is None:
            camera.up = (0.0, 0.0, 1.0)
        else:
            self._client.camera.up_direction = (0.0, 0.0, 1.0)

        server.scene.add_frame("/arm", show_axes=False)
        self._viser_arm = ViserUrdf(server, self._urdf, root_node_name="/arm")
        server.scene.add_frame("/ghost", show_axes=False)
        self._viser_ghost = ViserUrdf(server, inflated(self._urdf, GHOST_INFLATE * size),
                                      root_node_name="/ghost",
                                      mesh_color_override=GHOST_COLOR)

        self._add_paths()

        self._spheres = [
            server.scene.add_icosphere(f"/usage/{name}", radius=radius,
                                       color=UNCONSTRAINED_COLOR, opacity=0.9, subdivisions=2,
                                       cast_shadow=False)
            for name, radius in zip(self.arm.joint_names, self._sphere_radii(size), strict=True)
        ]

    def _add_paths(self) -> None:
        """The end-effector paths (actual, reference) of every run; the driver's shown."""
        scene = self.ui.scene
        self._paths = []
        for r, (act, ref) in enumerate(self._ee):
            vis = r == self._driver
            h_act = scene.add_line_segments(
                f"/paths/{r}/actual", np.stack([act[:-1], act[1:]], axis=1), PATH_COLOR,
                thickness=3.0, thickness_units="screen", visible=vis) if len(act) > 1 else None
            h_ref = scene.add_line_segments(
                f"/paths/{r}/reference", np.stack([ref[:-1], ref[1:]], axis=1),
                REF_PATH_COLOR, thickness=2.0, thickness_units="screen",
                visible=vis) if len(ref) > 1 else None
            self._paths.append((h_act, h_ref))

    def _sphere_radii(self, size: float) -> list[float]:
        """Per joint, a sphere a little thicker than the links it joins (the smallest extent of
        their meshes, so it shows outside them), 1.5 % to 7 % of the arm's size."""
        scene = self._urdf.scene
        link_r: dict[str, float] = {}
        if scene is not None:
            parents = scene.graph.transforms.parents
            for gname, geom in scene.geometry.items():
                link = parents.get(gname)
                raw = getattr(geom, "extents", None)
                ext = np.sort(np.asarray(raw if raw is not None else (0, 0, 0), dtype=float))
                link_r[link] = max(link_r.get(link, 0.0), float(ext[0]) / 2.0)
        radii = []
        for name in self.arm.joint_names:
            joint = self._urdf.joint_map.get(name)
            r = 0.0
            if joint is not None:
                r = max(link_r.get(joint.child, 0.0), link_r.get(joint.parent, 0.0))
            radii.append(float(np.clip(1.1 * r, 0.015 * size, 0.07 * size)))
        return radii

    def _build_gui(self) -> None:
        gui = self.ui.gui
        arm, runs = self.arm, self.runs
        gui.main_panel.dock_left()
        gui.main_panel.set_width(370)
        gui.add_markdown(
            f"**{arm.name}** ({arm.n_joints} joints): "
            + ", ".join(f"<span style='color:{color}'>**{r.label}**</span>"
                        for r, (color, _) in zip(runs, run_styles(runs), strict=True)))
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
        # A scroll box: tables of many runs scroll sideways instead of being cut.
        return ("<div style='overflow-x: auto; font-size: 0.85em'>\n\n"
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

    @property
    def scene_pending(self) -> bool:
        """A scene update of :meth:`set_runs` is still to be sent."""
        timer = self._scene_timer
        return timer is not None and timer.is_alive()

    def _update_scene(self) -> None:
        """The end-effector paths and the arm of the runs shown (after :meth:`set_runs`)."""
        with self._lock:
            if self._stop.is_set():
                return
            runs = self.runs
            self._ee = [(self._path_of(r.q[self._path_rows(r)]),
                         self._path_of(r.q_ref[self._path_rows(r)])) for r in runs]
            with self.ui.atomic():
                for handles in self._paths:
                    for h in handles:
                        if h is not None:
                            h.remove()
                self._add_paths()
                self._update_visibility()
            self._render(self._t, force_plots=False)

    def _path_of(self, q: np.ndarray) -> np.ndarray:
        """The end-effector path of the joint positions ``q`` (rows), remembered for the
        paths of the page's runs (a run shown again, or the same reference, is not
        recomputed)."""
        key = (q.shape, q.tobytes())
        cache = self._path_cache
        if key not in cache:
            if len(cache) >= 16:
                cache.pop(next(iter(cache)))
            cache[key] = self.arm.end_effector_path(q)
        return cache[key]

    @property
    def driver(self) -> Run:
        """The run that drives the 3D arm."""
        return self.runs[self._driver]

    def _set_ghost(self, on: bool) -> None:
        self._viser_ghost.show_visual = on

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
                # Every frame, like the clock: the table shows the sample the arm shows.
                self._usage_md.content = self._usage_text(run, k, usage)
            if slow:
                self._last_plot = now
                for h, s in zip(self._err_handles + self._tau_handles,
                                self._err_specs + self._tau_specs, strict=True):
                    h.data = s.data_at(t)

    def _update_spheres(self, q: np.ndarray, usage: np.ndarray) -> None:
        data = self._pin_data
        pin.forwardKinematics(self.arm.model, data, q)
        for j, sphere in enumerate(self._spheres):
            sphere.position = tuple(float(x) for x in data.oMi[j + 1].translation)
            sphere.color = usage_color(float(usage[j]))

    @staticmethod
    def _usage_text(run: Run, k: int, usage: np.ndarray) -> str:
        lines = ["| joint | e [rad] | usage |", "|---|---|---|"]
        for j, name in enumerate(run.joint_names):
            u = usage[j]
            pct = "unconstrained" if not math.isfinite(u) else f"{100 * u:.1f} %"
            lines.append(f"| {name} | {run.e[k, j]:.3g} | {pct} |")
        return f"run **{run.label}**, sample t = {run.t[k]:.3f} s\n\n" + "\n".join(lines)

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
