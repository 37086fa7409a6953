"""Reading and checking the run folders a viewer page shows, and the arm they are of.

Everything here runs before any server starts: a folder that is not a run, a truncated
``trajectory.npz``, arrays of inconsistent shapes, a run of another arm than the one its
``meta.arm`` names, or runs of different arms on one page each raise a one-line
:class:`ViewerError`.
"""

from __future__ import annotations

import json
import logging
import warnings
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cdm_arm import Arm, ArmNotice, CdmArmError, DefaultTransmissionWarning, load_arm
from cdm_arm.model.link_inertia import InertiaOptions
from cdm_arm.outdir import is_complete
from viewer.cables import CableView, read_cables

__all__ = ["ViewerError", "Run", "find_run_dirs", "load_run", "load_runs", "load_arm_of",
           "check_same_arm", "run_from_result", "PackageResolver", "capsule_visuals",
           "load_visual_urdf",
           "actuated_index", "urdf_configuration"]

logger = logging.getLogger("viewer")

#: Arrays of trajectory.npz the viewer needs (the file may hold more).
REQUIRED_ARRAYS = ("t", "q", "q_ref", "e", "tau_m", "env_low", "env_high")


class ViewerError(CdmArmError, ValueError):
    """Bad viewer input: not a run folder, unreadable files, mismatched arm, busy port."""


@dataclass
class Run:
    """One run folder, as the viewer uses it.

    Attributes:
        label: Name shown on the page (the folder name, made unique on the page).
        path: The run folder.
        metrics: ``metrics.json`` as read.
        joint_names: Column names of the arrays (Pinocchio order of the run's arm).
        t: Sample times [s], ``(N,)``.
        q, q_ref, e, tau_m, env_low, env_high: ``(N, n)`` arrays of ``trajectory.npz``.
        arm_source: ``meta.arm`` of the run (URDF path or example-robot-data name).
        ghost: Drawn as a ghost for comparison (translucent, dashed): the run before the
            last change on a ``cdm-arm tune`` page.
        partial: The command that wrote the folder did not finish (``partial.json``, or a
            manifest whose state is not ``complete``: :func:`cdm_arm.outdir.is_complete`).
    """

    label: str
    path: Path
    metrics: dict[str, Any]
    joint_names: tuple[str, ...]
    t: np.ndarray
    q: np.ndarray
    q_ref: np.ndarray
    e: np.ndarray
    tau_m: np.ndarray
    env_low: np.ndarray
    env_high: np.ndarray
    arm_source: str
    arm: Arm | None = field(default=None, repr=False)
    ghost: bool = False
    #: Why the folder is partial (its ``partial.json``, or an interrupted run's metadata):
    #: the page says so; ``None`` for a complete run.
    partial: str | None = None
    #: A run through a cable routing: its tensions, slack flags, bounds and routing
    #: (:mod:`viewer.cables`); ``None`` for a per-joint run.
    cables: CableView | None = None

    @property
    def controller(self) -> str:
        return str(self.metrics.get("controller", self.label))

    @property
    def violation(self) -> dict[str, Any] | None:
        v = self.metrics.get("envelope_violation")
        return v if isinstance(v, dict) else None

    def index_at(self, t: float) -> int:
        """Index of the last sample at or before ``t`` (clamped to the run)."""
        k = int(np.searchsorted(self.t, t, side="right")) - 1
        return min(max(k, 0), len(self.t) - 1)


# ---------------------------------------------------------------------- folders
def _is_run_like(d: Path) -> bool:
    return (d / "metrics.json").is_file() or (d / "trajectory.npz").is_file()


def _check_run_files(d: Path) -> None:
    for name in ("metrics.json", "trajectory.npz"):
        if not (d / name).is_file():
            other = "trajectory.npz" if name == "metrics.json" else "metrics.json"
            raise ViewerError(f"{d / name}: missing (the run folder {d} has {other} but no "
                              f"{name})")


def find_run_dirs(folder: str | Path) -> list[Path]:
    """The run folders in ``folder``: itself if it is a run (``metrics.json`` and
    ``trajectory.npz``), else its run subfolders (a compare folder), sorted by name."""
    d = Path(folder)
    if not d.exists():
        raise ViewerError(f"{d}: no such folder")
    if not d.is_dir():
        raise ViewerError(f"{d}: not a folder (give a run folder or a compare folder)")
    if _is_run_like(d):
        _check_run_files(d)
        return [d]
    subs = sorted(p for p in d.iterdir() if p.is_dir() and _is_run_like(p))
    if not subs:
        raise ViewerError(f"{d}: not a run folder (no metrics.json and trajectory.npz) and "
                          "no run subfolders in it")
    for sub in subs:
        _check_run_files(sub)
    return subs


# ---------------------------------------------------------------------- one run
def _read_metrics(path: Path) -> dict[str, Any]:
    try:
        metrics = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ViewerError(f"{path}: not valid JSON (truncated or corrupt?): {exc}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ViewerError(f"{path}: cannot read: {exc}") from exc
    if not isinstance(metrics, dict):
        raise ViewerError(f"{path}: expected a JSON object, got {type(metrics).__name__}")
    return metrics


def _read_trajectory(path: Path) -> tuple[dict[str, np.ndarray], tuple[str, ...]]:
    try:
        with np.load(path, allow_pickle=False) as z:
            if not hasattr(z, "files"):
                raise ViewerError(f"{path}: not an .npz archive")
            missing = [k for k in (*REQUIRED_ARRAYS, "joint_names") if k not in z.files]
            if missing:
                raise ViewerError(f"{path}: missing array(s) {missing}")
            arrays = {k: np.asarray(z[k], dtype=float) for k in REQUIRED_ARRAYS}
            names = np.asarray(z["joint_names"])
    except ViewerError:
        raise
    except (zipfile.BadZipFile, zlib.error, ValueError, KeyError, EOFError, OSError,
            TypeError, AttributeError) as exc:
        raise ViewerError(f"{path}: cannot read (truncated or corrupt file?): "
                          f"{type(exc).__name__}: {exc}") from exc
    if names.ndim != 1 or names.size == 0:
        raise ViewerError(f"{path}: 'joint_names' should be a non-empty list of names, its "
                          f"shape is {names.shape}")
    return arrays, tuple(str(s) for s in names)


def _check_shapes(path: Path, arrays: dict[str, np.ndarray], names: tuple[str, ...]) -> None:
    t = arrays["t"]
    if t.ndim != 1 or t.size == 0:
        raise ViewerError(f"{path}: array 't' should have shape (N,) with N >= 1, its shape "
                          f"is {t.shape}")
    n_samples, n = t.size, len(names)
    for key in REQUIRED_ARRAYS[1:]:
        shape = arrays[key].shape
        if shape != (n_samples, n):
            raise ViewerError(
                f"{path}: array '{key}' has shape {shape}, expected ({n_samples}, {n}) "
                f"(t has {n_samples} samples, joint_names {n} joints)")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise ViewerError(f"{path}: array 't' should be finite and non-decreasing")
    for key in ("q", "q_ref"):
        bad = ~np.isfinite(arrays[key])
        if bad.any():
            k, j = (int(i) for i in np.argwhere(bad)[0])
            raise ViewerError(f"{path}: array '{key}' is not finite at sample {k}, joint "
                              f"'{names[j]}'")


def load_run(run_dir: str | Path) -> Run:
    """Read and check one run folder (the arm is not loaded here)."""
    d = Path(run_dir)
    _check_run_files(d)
    mpath, tpath = d / "metrics.json", d / "trajectory.npz"
    metrics = _read_metrics(mpath)
    arrays, names = _read_trajectory(tpath)
    _check_shapes(tpath, arrays, names)
    m_names = metrics.get("joint_names")
    if m_names is not None and [str(x) for x in m_names] != list(names):
        raise ViewerError(f"{mpath}: joint_names {list(m_names)} differ from those of "
                          f"{tpath} {list(names)}")
    meta = metrics.get("meta") if isinstance(metrics.get("meta"), dict) else {}
    source = meta.get("arm") or meta.get("arm_source")
    if not isinstance(source, str) or not source:
        raise ViewerError(f"{mpath}: no meta.arm: cannot tell which arm the run is of")
    return Run(label=d.name, path=d, metrics=metrics, joint_names=names,
               arm_source=source, partial=_partial_reason(d, meta),
               cables=_read_cables(tpath, len(arrays["t"]), len(names)), **arrays)


def _read_cables(path: Path, n_samples: int, n_joints: int) -> CableView | None:
    """The run's cable arrays (:func:`viewer.cables.read_cables`), checked."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return read_cables(z, n_samples, n_joints)
    except (ValueError, KeyError, OSError, zipfile.BadZipFile, zlib.error) as exc:
        raise ViewerError(f"{path}: cable arrays: {exc}") from exc


def _partial_reason(d: Path, meta: dict[str, Any]) -> str | None:
    """Why run folder ``d`` is partial: the reason of its ``partial.json`` (the command did
    not finish), or ``"interrupted"`` from the run's metadata; ``None`` if complete."""
    from cdm_arm.outdir import PARTIAL_NAME

    marker = d / PARTIAL_NAME
    if marker.is_file():
        try:
            info = json.loads(marker.read_text(encoding="utf-8"))
            reason = info.get("reason") if isinstance(info, dict) else None
        except (OSError, ValueError, UnicodeDecodeError):
            reason = None
        return str(reason) if reason else "the command that wrote it did not finish"
    if meta.get("interrupted"):
        return "interrupted before the end of the run"
    if not is_complete(d):  # its manifest says the command did not finish
        return "the command that wrote it did not finish"
    return None


# ---------------------------------------------------------------------- the arm
def _resolve_arm_source(source: str, run_dir: Path) -> str:
    looks_like_path = source.endswith((".urdf", ".xml")) or "/" in source or "\\" in source
    if not looks_like_path:
        return source
    p = Path(source)
    if p.is_absolute():
        return str(p)
    for base in (Path.cwd(), run_dir, run_dir.parent):
        if (base / p).is_file():
            return str((base / p).resolve())
    return source


def load_arm_of(run: Run, cache: dict[str, Arm] | None = None) -> Arm:
    """The arm the run's ``meta.arm`` names; its joints must be the run's."""
    key = _resolve_arm_source(run.arm_source, run.path)
    meta = run.metrics.get("meta") if isinstance(run.metrics.get("meta"), dict) else {}
    inertia = meta.get("arm_inertia")  # how the run's loader made inertias physical
    options = InertiaOptions(**inertia) if isinstance(inertia, dict) else None
    arm = cache.get(key) if cache is not None else None
    if arm is None:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DefaultTransmissionWarning)
                warnings.simplefilter("ignore", ArmNotice)  # said when the run was made;
                arm = load_arm(key, inertia=options)  # missing meshes: load_visual_urdf
        except CdmArmError as exc:
            raise ViewerError(f"{run.path / 'metrics.json'}: cannot load the run's arm "
                              f"(meta.arm = {run.arm_source!r}): {exc}") from exc
        if cache is not None:
            cache[key] = arm
    if tuple(arm.joint_names) != tuple(run.joint_names):
        raise ViewerError(
            f"{run.path}: the run's joints {list(run.joint_names)} do not match the joints "
            f"{list(arm.joint_names)} of its arm {arm.source!r} ({arm.urdf_path}): "
            "a run of a different arm?")
    run.arm = arm
    return arm


def check_same_arm(runs: list[Run]) -> Arm:
    """All runs of one page must be of one arm (same URDF file and joints)."""
    first = runs[0]
    assert first.arm is not None
    for run in runs[1:]:
        assert run.arm is not None
        same = (Path(run.arm.urdf_path).resolve() == Path(first.arm.urdf_path).resolve()
                and run.arm.joint_names == first.arm.joint_names)
        if not same:
            raise ViewerError(
                f"runs of different arms cannot share a page: {first.path} is of "
                f"{first.arm.source!r}, {run.path} is of {run.arm.source!r}")
    return first.arm


def _unique_labels(runs: list[Run]) -> None:
    labels = [r.label for r in runs]  # a folder's name, or the label of an in-memory result
    for i, r in enumerate(runs):
        if labels.count(r.label) > 1 and r.path.is_dir():
            labels[i] = f"{r.path.parent.name}/{r.path.name}"
    seen: dict[str, int] = {}
    for i, r in enumerate(runs):
        n = seen.get(labels[i], 0)
        seen[labels[i]] = n + 1
        r.label = labels[i] if n == 0 else f"{labels[i]} ({n + 1})"


def run_from_result(result: Any, label: str | None = None) -> Run:
    """A run of the page from an in-memory :class:`cdm_arm.SimulationResult` (nothing
    written to disk): its arrays and the metrics its metrics.json would hold."""
    metrics = result.metrics()
    metrics.update(meta=dict(result.meta), dt=result.dt, duration=result.duration)
    source = result.meta.get("arm") or result.meta.get("arm_source")
    name = label or result.controller
    if not isinstance(source, str) or not source:
        raise ViewerError(f"result {name!r}: no meta['arm']: cannot tell which arm it is of")
    arrays = {k: np.asarray(getattr(result, k), dtype=float) for k in REQUIRED_ARRAYS}
    where = Path(f"<result {name}>")
    _check_shapes(where, arrays, tuple(result.joint_names))
    cables = getattr(result, "cables", None)
    view = None if cables is None else CableView(
        tuple(cables.cable_names), np.asarray(cables.tensions, float),
        np.asarray(cables.slack, bool), np.asarray(cables.tension_min, float),
        np.asarray(cables.tension_max, float), np.asarray(cables.routing, float))
    return Run(label=name, path=where, metrics=metrics, joint_names=tuple(result.joint_names),
               arm_source=source, cables=view, **arrays)


def _is_result(item: Any) -> bool:
    return all(hasattr(item, a) for a in ("metrics", "joint_names", "tau_m", "meta"))


def load_runs(dirs: Any) -> tuple[list[Run], Arm]:
    """Read and check every run of the page and their common arm. Items: run folders,
    compare folders, in-memory results (``SimulationResult``) or ``(label, result)`` pairs.
    Raises :class:`ViewerError` at the first problem."""
    if not dirs:
        raise ViewerError("no run folder given")
    runs: list[Run] = []
    run_dirs: list[Path] = []
    for d in dirs:
        if isinstance(d, tuple) and len(d) == 2 and _is_result(d[1]):
            runs.append(run_from_result(d[1], str(d[0])))
            continue
        if _is_result(d):
            runs.append(run_from_result(d))
            continue
        for rd in find_run_dirs(d):
            if rd.resolve() not in [r.resolve() for r in run_dirs]:
                run_dirs.append(rd)
                runs.append(load_run(rd))
    cache: dict[str, Arm] = {}
    for run in runs:
        load_arm_of(run, cache)
    arm = check_same_arm(runs)
    _unique_labels(runs)
    return runs, arm


# ---------------------------------------------------------------------- visual URDF
class PackageResolver:
    """yourdfpy filename handler: ``package://pkg/rest`` and relative mesh paths resolved
    against the arm's package folders (and their parents), then the URDF's folder.

    A mesh that cannot be found is logged once as a warning naming the file; yourdfpy then
    draws the link without it."""

    def __init__(self, package_dirs: tuple[str, ...] | list[str], urdf_dir: Path) -> None:
        bases: list[Path] = []
        for d in [*package_dirs, str(urdf_dir)]:
            p = Path(d).resolve()
            for cand in (p, *p.parents):
                if cand not in bases:
                    bases.append(cand)
        self.bases = bases
        self.urdf_dir = Path(urdf_dir).resolve()
        self.missing: list[str] = []
        self._no_collada_warned = False

    def _loadable(self, path: str, raw: str) -> str:
        """``path``, unless it is a COLLADA mesh and pycollada (trimesh's reader) is missing:
        then the link is drawn without it, with a warning."""
        if not path.lower().endswith(".dae"):
            return path
        try:
            import collada  # noqa: F401
        except ImportError:
            if not self._no_collada_warned:
                self._no_collada_warned = True
                logger.warning("viewer: warning: pycollada is not installed: the .dae meshes "
                               "(e.g. %s) are not drawn (pip install pycollada)", raw)
            self.missing.append(raw)
            return path + ".unreadable-without-pycollada"
        return path

    def __call__(self, fname: str) -> str:
        raw = fname
        if fname.startswith("file://"):
            fname = fname[len("file://"):]
        rel = fname[len("package://"):] if fname.startswith("package://") else None
        if rel is None:
            p = Path(fname)
            if p.is_absolute():
                if p.is_file():
                    return self._loadable(str(p), raw)
                return self._missing(raw, str(p))
            if (self.urdf_dir / p).is_file():
                return self._loadable(str(self.urdf_dir / p), raw)
            rel = fname
        parts = Path(rel).parts
        for k in range(len(parts)):
            tail = Path(*parts[k:])
            for base in self.bases:
                cand = base / tail
                if cand.is_file():
                    return self._loadable(str(cand), raw)
        return self._missing(raw, str(self.urdf_dir / rel))

    def _missing(self, raw: str, guess: str) -> str:
        if raw not in self.missing:
            self.missing.append(raw)
            logger.warning("viewer: warning: mesh file not found: %s (searched %s); the link "
                           "is drawn as a capsule", raw, ", ".join(str(b) for b in self.bases[:3]))
        return guess


def _frame_z_to(direction: np.ndarray) -> np.ndarray:
    """A rotation taking the z axis onto the unit vector ``direction`` (Rodrigues)."""
    z = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(z, direction), float(z @ direction)
    s = float(np.linalg.norm(v))
    if s < 1e-9:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + vx + vx @ vx * ((1.0 - c) / s**2)


def capsule_visuals(robot: Any, link_name: str) -> list[Any]:
    """Capsules (a cylinder and two spheres each) from the link's frame to each of its child
    joints, or to twice its centre of mass for a tip link: what the viewer draws for a link
    whose mesh is missing. Segments shorter than 1 mm are not drawn."""
    import yourdfpy

    ends = [np.asarray(j.origin, dtype=float)[:3, 3] for j in robot.joints
            if j.parent == link_name and j.origin is not None]
    link = next(lk for lk in robot.links if lk.name == link_name)
    if not ends and link.inertial is not None and link.inertial.origin is not None:
        ends = [2.0 * np.asarray(link.inertial.origin, dtype=float)[:3, 3]]
    ends = [p for p in ends if np.linalg.norm(p) > 1e-3]
    if not ends:
        return []
    radius = float(np.clip(0.1 * max(np.linalg.norm(p) for p in ends), 0.008, 0.04))
    grey = yourdfpy.Material(name="cdm_capsule", color=yourdfpy.Color(
        rgba=np.array([0.62, 0.63, 0.67, 1.0])))
    visuals = []
    for k, p in enumerate(ends):
        length = float(np.linalg.norm(p))
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = _frame_z_to(p / length), p / 2
        visuals.append(yourdfpy.Visual(
            name=f"{link_name}_capsule_{k}", origin=pose, material=grey,
            geometry=yourdfpy.Geometry(cylinder=yourdfpy.Cylinder(radius=radius, length=length))))
        for end in (np.zeros(3), p):
            ball = np.eye(4)
            ball[:3, 3] = end
            visuals.append(yourdfpy.Visual(
                name=f"{link_name}_capsule_{k}_end_{int(end.any())}", origin=ball, material=grey,
                geometry=yourdfpy.Geometry(sphere=yourdfpy.Sphere(radius=radius))))
    return visuals


def _with_capsules(robot: Any, missing: list[str]) -> list[str]:
    """Replace the visuals of missing meshes by capsules (every link gets them when the URDF
    has no visual at all); return the links changed."""
    no_visuals = not any(link.visuals for link in robot.links)
    changed = []
    for link in robot.links:
        lost = [v for v in link.visuals if v.geometry is not None
                and v.geometry.mesh is not None and v.geometry.mesh.filename in missing]
        if not lost and not no_visuals:
            continue
        link.visuals = [v for v in link.visuals if v not in lost] + capsule_visuals(
            robot, link.name)
        changed.append(link.name)
    return changed


def load_visual_urdf(arm: Arm, package_dirs: Any = ()) -> Any:
    """The arm's URDF as a yourdfpy model with its visual meshes (missing meshes warned,
    drawn as capsules between the link's joint frames); ``package://`` URIs are looked up in
    ``package_dirs`` first, then in the arm's."""
    import yourdfpy

    for d in package_dirs:
        if not Path(d).is_dir():
            raise ViewerError(f"{d}: package folder not found (--package-dir)")
    resolver = PackageResolver([*map(str, package_dirs), *arm.package_dirs],
                               Path(arm.urdf_path).parent)
    ylog = logging.getLogger("yourdfpy")
    level = ylog.level
    ylog.setLevel(logging.ERROR)  # its "Can't find" duplicates our warning
    options = dict(build_scene_graph=True, load_meshes=True, build_collision_scene_graph=False,
                   load_collision_meshes=False, filename_handler=resolver)
    try:
        urdf = yourdfpy.URDF.load(str(arm.urdf_path), **options)
        capsules = _with_capsules(urdf.robot, list(resolver.missing))
        if capsules:
            urdf = yourdfpy.URDF(robot=urdf.robot, **options)
    except Exception as exc:  # yourdfpy/trimesh raise many kinds; name the file
        raise ViewerError(f"{arm.urdf_path}: cannot load the URDF for display: "
                          f"{type(exc).__name__}: {exc}") from exc
    finally:
        ylog.setLevel(level)
    urdf._viewer_missing_meshes = list(resolver.missing)  # noqa: SLF001 - for callers/tests
    urdf._viewer_capsule_links = capsules  # noqa: SLF001 - for callers/tests
    return urdf


def actuated_index(urdf: Any, joint_names: tuple[str, ...], urdf_path: Path) -> np.ndarray:
    """For each run joint (in run order), its index in yourdfpy's actuated joint vector."""
    names = list(urdf.actuated_joint_names)
    missing = [j for j in joint_names if j not in names]
    if missing:
        raise ViewerError(f"{urdf_path}: joint(s) {missing} of the run are not actuated joints "
                          f"of the URDF (actuated: {names})")
    return np.array([names.index(j) for j in joint_names], dtype=int)


def urdf_configuration(urdf: Any, joint_names: tuple[str, ...] | list[str], q: np.ndarray,
                       urdf_path: Path | str = "URDF") -> np.ndarray:
    """yourdfpy's configuration vector (its actuated-joint order) for the positions ``q``
    given in ``joint_names`` order: joints are matched by name, the others (e.g. the Panda's
    fingers) stay at 0."""
    index = actuated_index(urdf, tuple(joint_names), Path(urdf_path))
    cfg = np.zeros(len(urdf.actuated_joint_names))
    cfg[index] = np.asarray(q, dtype=float)
    return cfg
