"""The viewer's 3D scene: the arm posed from a run's q(t) (its URDF through viser's
``ViserUrdf``), the translucent ghost at q_ref(t), the end-effector paths of both, and a sphere
per joint coloured by how much of its envelope the joint uses now (:func:`usage_of`,
:func:`usage_color`); the methods that build and update it are :class:`SceneMixin`'s.
"""

from __future__ import annotations

import colorsys
import copy
import math
from typing import Any

import numpy as np
import pinocchio as pin
from viser.extras import ViserUrdf

from cdm_arm.names import html_escape, md_escape
from viewer.cables import SLACK_COLOR, cable_segments, tension_text
from viewer.data import Run
from viewer.plots import run_styles

__all__ = ["SceneMixin", "usage_of", "usage_color", "inflated", "tension_colors"]

#: Points of each end-effector path drawn.
PATH_POINTS = 2000

GHOST_COLOR = (0.30, 0.62, 1.00, 0.35)
#: The ghost's surfaces sit this fraction of the arm's size outside the arm's (along the
#: vertex normals), so the two never z-fight where they coincide.
GHOST_INFLATE = 0.006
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


def tension_colors(tensions: np.ndarray, tension_max: np.ndarray,
                   slack: np.ndarray) -> np.ndarray:
    """RGB per cable, (c, 3) uint8: hue from green (no tension) to red (at or beyond its
    bound; an unbounded cable is scaled to the largest finite bound, else to its own
    tension), grey while slack."""
    finite = np.isfinite(tension_max)
    scale = np.where(finite, tension_max,
                     np.max(tension_max[finite]) if finite.any() else np.maximum(tensions, 1.0))
    out = np.empty((len(tensions), 3), dtype=np.uint8)
    for j, (t, s) in enumerate(zip(tensions, scale, strict=True)):
        out[j] = SLACK_COLOR if slack[j] else usage_color(float(np.clip(t / s, 0.0, 1.0)))
    return out


class SceneMixin:
    """The 3D scene of :class:`~viewer.app.ViewerApp` (a mixin: it reads the app's runs, server
    and handles)."""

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
        self._cable_lines: Any = None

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

    def _set_ghost(self, on: bool) -> None:
        self._viser_ghost.show_visual = on

    def _update_spheres(self, q: np.ndarray, usage: np.ndarray) -> None:
        data = self._pin_data
        pin.forwardKinematics(self.arm.model, data, q)
        for j, sphere in enumerate(self._spheres):
            sphere.position = tuple(float(x) for x in data.oMi[j + 1].translation)
            sphere.color = usage_color(float(usage[j]))

    def _update_cables(self, run: Run, q: np.ndarray, k: int) -> None:
        """The cables of a routed run at sample ``k`` (after :meth:`_update_spheres` posed
        the joints at ``q``): one line-segment set, hidden for a run without cables."""
        lines = getattr(self, "_cable_lines", None)
        view = run.cables
        if view is None:
            if lines is not None:
                lines.visible = False
            return
        data = self._pin_data
        joints = np.array([data.oMi[j].translation for j in range(1, self.arm.model.njoints)])
        end = self.arm.end_effector_path(q[None, :])[0]
        segs, owner = cable_segments(joints, end, view.routing, self._size)
        rgb = tension_colors(view.tensions[k], view.tension_max, view.slack[k])[owner]
        colors = np.repeat(rgb[:, None, :], 2, axis=1)
        if lines is None or lines.points.shape != segs.shape:
            if lines is not None:
                lines.remove()
            self._cable_lines = self.ui.scene.add_line_segments(
                "/cables", segs, colors, thickness=5.0, thickness_units="screen")
        else:
            lines.points, lines.colors, lines.visible = segs, colors, True

    def _header_text(self, runs: list[Run]) -> str:
        """The arm and the runs, in their colours; a run whose command did not finish
        (``partial.json``, or a manifest not ``complete``) is marked partial."""
        text = f"**{md_escape(self.arm.name)}** ({self.arm.n_joints} joints): " + ", ".join(
            f"<span style='color:{html_escape(color)}'>**{md_escape(r.label)}**</span>"
            + (" (**partial**: its command did not finish)" if r.partial else "")
            for r, (color, _) in zip(runs, run_styles(runs), strict=True))
        return text

    @staticmethod
    def _usage_text(run: Run, k: int, usage: np.ndarray) -> str:
        lines = ["| joint | e [rad] | usage |", "|---|---|---|"]
        for j, name in enumerate(run.joint_names):
            u = usage[j]
            pct = "unconstrained" if not math.isfinite(u) else f"{100 * u:.1f} %"
            lines.append(f"| {md_escape(name)} | {run.e[k, j]:.3g} | {pct} |")
        cables = "" if run.cables is None else "\n\n" + tension_text(run.cables, k)
        return (f"run **{md_escape(run.label)}**, sample t = {run.t[k]:.3f} s\n\n"
                + "\n".join(lines) + cables)
