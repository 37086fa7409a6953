"""Any fixed-base URDF arm on Pinocchio: the rigid-link dynamics M(q), C(q, q̇), g(q).

:func:`load_arm` takes a URDF path or an example-robot-data robot name and returns an
:class:`Arm`. Every dynamic quantity comes from Pinocchio (CRBA, RNEA, ABA); none is
hand-written here.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..errors import ModelError, did_you_mean, read_text_file, read_toml
from .link_inertia import InertiaOptions, physical_text
from .model_check import check_mass_matrix, check_moving_bodies
from .routing import CableRouting, is_routing_file
from .transmission import Transmission
from .urdf_check import check_urdf_text, missing_meshes
from .urdf_model import END_EFFECTOR_WORDS, build_model

__all__ = ["Arm", "ArmNotice", "DESK_ARMS_ON_FREE_FLYER", "DefaultTransmissionWarning",
           "END_EFFECTOR_WORDS", "MissingMeshWarning", "load_arm"]


class DefaultTransmissionWarning(UserWarning):
    """The arm came without a transmission; the documented default rule was used."""


class ArmNotice(UserWarning):
    """The loader changed something to make the arm simulable (locked joints, unbounded
    joints, dropped [0, 0] limits) or a robot name does not load what it says; the same lines
    are in :attr:`Arm.notices`."""


class MissingMeshWarning(ArmNotice):
    """Mesh files of the URDF cannot be found (dynamics are fine; viewers draw a capsule):
    one warning per arm, its message a one-line summary.

    Attributes:
        meshes: Every missing mesh URI, in the file's order.
    """

    def __init__(self, message: str, meshes: Iterable[str] = ()) -> None:
        super().__init__(message)
        self.meshes = tuple(meshes)


def _vector(x: object, n: int, name: str, source: object = None) -> np.ndarray:
    """``x`` as a finite float array of shape ``(n,)``, or a ModelError naming it."""
    arr = np.asarray(x, dtype=float)
    if arr.shape != (n,):
        raise ModelError(
            f"'{name}' should be a flat vector of shape ({n},), its shape is {arr.shape}",
            source=source,
            field=name,
            value=arr.shape,
        )
    if not np.all(np.isfinite(arr)):
        i = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise ModelError(
            f"'{name}' is not finite at index {i}: {arr[i]!r}",
            source=source,
            field=name,
            value=arr[i],
        )
    return arr


class Arm:
    """A fixed-base serial or tree arm: Pinocchio model plus per-joint cable transmission.

    Attributes:
        name: Robot name (URDF ``<robot name>`` or the example-robot-data name).
        source: The URDF path or robot name it was loaded from.
        urdf_path: Path of the URDF file (for viewers).
        package_dirs: Folders in which ``package://`` mesh URIs are resolved.
        model: The Pinocchio model (gripper/finger joints locked).
        joint_names: Actuated joint names, in Pinocchio's order (the order of every array).
        n_joints: Number of actuated joints.
        lower_limits, upper_limits: Joint position limits [rad or m], shape ``(n_joints,)``.
        locked_joints: Names of the joints locked out of the model.
        unbounded_joints: Joints with no position limits (continuous, or [0, 0] in the file).
        merged_links: ``{link: moving joint}`` for links on fixed joints, merged by Pinocchio
            into the moving body they hang on (``"world"`` when fixed to the base).
        notices: One line per change the loader made (also issued as :class:`ArmNotice`).
        transmission: The cable transmission, one entry per joint.
        ee_frame: Name of the frame taken as end effector (the last body frame).
    """

    def __init__(
        self,
        model: pin.Model,
        *,
        name: str,
        source: str,
        urdf_path: Path,
        package_dirs: tuple[str, ...] = (),
        locked_joints: tuple[str, ...] = (),
        transmission: Transmission | CableRouting | Mapping[str, object] | str | Path | None = None,
        unbounded_joints: tuple[str, ...] = (),
        merged_links: Mapping[str, str] | None = None,
        notices: tuple[str, ...] = (),
    ) -> None:
        self.model = model
        self.data = model.createData()
        self.name = name
        self.source = source
        self.urdf_path = Path(urdf_path)
        self.package_dirs = tuple(package_dirs)
        self.locked_joints = tuple(locked_joints)
        self.unbounded_joints = tuple(unbounded_joints)
        self.merged_links = dict(merged_links or {})
        self.notices = tuple(notices)
        self.joint_names: tuple[str, ...] = tuple(model.names[1:])
        self.n_joints = model.nv
        self.lower_limits = np.array(model.lowerPositionLimit, dtype=float)
        self.upper_limits = np.array(model.upperPositionLimit, dtype=float)
        body_frames = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
        self.ee_frame = body_frames[-1] if body_frames else model.frames[-1].name
        self._ee_frame_id = model.getFrameId(self.ee_frame)
        #: The cable routing when the transmission is one (a routing file or a
        #: :class:`CableRouting`), else None; ``transmission`` is then its per-joint,
        #: taut, quasi-static equivalent (:meth:`CableRouting.to_transmission`).
        self.routing: CableRouting | None = None
        self.transmission = self._resolve_transmission(transmission)

    # ------------------------------------------------------------------ transmission
    def _resolve_transmission(
        self, transmission: Transmission | CableRouting | Mapping[str, object] | str | Path
        | None
    ) -> Transmission:
        if isinstance(transmission, CableRouting):
            if transmission.joint_names != self.joint_names:
                raise ModelError(
                    f"routing joints {list(transmission.joint_names)} do not match the "
                    f"arm's joints {list(self.joint_names)}", source=transmission.source,
                    value=list(transmission.joint_names))
            self.routing = transmission
            return transmission.to_transmission()
        if isinstance(transmission, str | Path):
            data = read_toml(Path(transmission), "transmission", ModelError)
            if is_routing_file(data):
                return self._resolve_transmission(CableRouting.from_mapping(
                    data, self.joint_names, source=str(transmission)))
        if isinstance(transmission, Transmission):
            if transmission.joint_names != self.joint_names:
                raise ModelError(
                    f"transmission joints {list(transmission.joint_names)} do not match the "
                    f"arm's joints {list(self.joint_names)}",
                    source=transmission.source,
                    value=list(transmission.joint_names),
                )
            return transmission
        if isinstance(transmission, Mapping):
            return Transmission.from_mapping(transmission, self.joint_names)
        if isinstance(transmission, str | Path):
            return Transmission.from_toml(transmission, self.joint_names)
        warnings.warn(
            f"{self.source}: no transmission given and no sidecar "
            f"'{self.urdf_path.stem}.transmission.toml'; using the default rule of "
            "Transmission.default_for",
            DefaultTransmissionWarning,
            stacklevel=4,
        )
        m_diag = np.diag(self.mass_matrix(self.neutral()))
        return Transmission.default_for(self.joint_names, m_diag)

    def with_transmission(self, transmission: Transmission) -> Arm:
        """A new arm on the same model with another transmission."""
        return Arm(
            self.model,
            name=self.name,
            source=self.source,
            urdf_path=self.urdf_path,
            package_dirs=self.package_dirs,
            locked_joints=self.locked_joints,
            transmission=transmission,
            **self._loader_facts(),
        )

    def _loader_facts(self) -> dict[str, object]:
        return {"unbounded_joints": self.unbounded_joints, "merged_links": self.merged_links,
                "notices": self.notices}

    def with_payload(self, payload: float = 0.0, mass_scale: float = 1.0) -> Arm:
        """A new arm whose link masses and inertias are scaled by ``mass_scale`` and with a
        point ``payload`` [kg] at the end-effector frame. The transmission is kept."""
        for name, value in (("payload", payload), ("mass_scale", mass_scale)):
            if isinstance(value, bool) or not isinstance(value, int | float | np.number):
                raise ModelError(f"{name} must be a number, got {value!r}",
                                 source=self.source, field=name, value=value)
        for name, value, ok in (
            ("payload", payload, payload >= 0),
            ("mass_scale", mass_scale, mass_scale > 0),
        ):
            if not (np.isfinite(value) and ok):
                raise ModelError(
                    f"{name} must be finite and {'>= 0' if name == 'payload' else '> 0'},"
                    f" got {value!r}",
                    source=self.source,
                    field=name,
                    value=value,
                )
        model = pin.Model(self.model)
        for i in range(1, model.njoints):
            inertia = model.inertias[i]
            model.inertias[i] = pin.Inertia(
                inertia.mass * mass_scale, inertia.lever, inertia.inertia * mass_scale
            )
        if payload > 0:
            frame = model.frames[self._ee_frame_id]
            if np.linalg.norm(frame.placement.translation) < 1e-9:
                warnings.warn(
                    f"{self.source}: the payload is put at frame '{self.ee_frame}', which lies "
                    f"on the axis of joint '{model.names[frame.parentJoint]}' (the URDF has no "
                    "tool frame beyond its last joint): it adds no gravity torque there; add "
                    "a fixed joint and a link at the tool point to carry it", ArmNotice,
                    stacklevel=2)
            point = pin.Inertia(payload, frame.placement.translation, np.zeros((3, 3)))
            model.inertias[frame.parentJoint] = model.inertias[frame.parentJoint] + point
        return Arm(
            model,
            name=self.name,
            source=self.source,
            urdf_path=self.urdf_path,
            package_dirs=self.package_dirs,
            locked_joints=self.locked_joints,
            transmission=self.transmission if self.routing is None else self.routing,
            **self._loader_facts(),
        )

    @property
    def revolute(self) -> np.ndarray:
        """Per joint, whether it is revolute (bounded or not; angles in rad) rather than
        prismatic (positions in m), shape ``(n_joints,)``."""
        kinds = [self.model.joints[i].shortname() for i in range(1, self.model.njoints)]
        return np.array([("Revolute" in k or k.startswith("JointModelR")) for k in kinds])

    # ------------------------------------------------------------------ dynamics (Pinocchio)
    def check_q(self, q: object, name: str = "q") -> np.ndarray:
        """``q`` as a finite array of shape ``(n_joints,)``, or a :class:`ModelError`."""
        return _vector(q, self.n_joints, name, self.source)

    def neutral(self) -> np.ndarray:
        """Pinocchio's neutral configuration (zero for revolute and prismatic joints)."""
        return np.array(pin.neutral(self.model))

    def mass_matrix(self, q: object) -> np.ndarray:
        """Joint-space inertia M(q) [kg·m²], symmetric, from CRBA."""
        q = self.check_q(q)
        M = pin.crba(self.model, self.data, q)
        return np.triu(M) + np.triu(M, 1).T

    def coriolis_matrix(self, q: object, dq: object) -> np.ndarray:
        """Coriolis/centrifugal matrix C(q, q̇) with Ṁ − 2C skew-symmetric (Pinocchio)."""
        q, dq = self.check_q(q), self.check_q(dq, "dq")
        return np.array(pin.computeCoriolisMatrix(self.model, self.data, q, dq))

    def gravity(self, q: object) -> np.ndarray:
        """Generalised gravity torque g(q) [N·m]."""
        return np.array(pin.computeGeneralizedGravity(self.model, self.data, self.check_q(q)))

    def nonlinear_effects(self, q: object, dq: object) -> np.ndarray:
        """C(q, q̇) q̇ + g(q) [N·m], from RNEA."""
        q, dq = self.check_q(q), self.check_q(dq, "dq")
        return np.array(pin.nonLinearEffects(self.model, self.data, q, dq))

    def inverse_dynamics(self, q: object, dq: object, ddq: object) -> np.ndarray:
        """τ = M q̈ + C q̇ + g [N·m], from RNEA."""
        q, dq, ddq = self.check_q(q), self.check_q(dq, "dq"), self.check_q(ddq, "ddq")
        return np.array(pin.rnea(self.model, self.data, q, dq, ddq))

    def forward_dynamics(self, q: object, dq: object, tau: object) -> np.ndarray:
        """q̈ = M⁻¹ (τ − C q̇ − g) [rad/s²], from ABA."""
        q, dq, tau = self.check_q(q), self.check_q(dq, "dq"), self.check_q(tau, "tau")
        return np.array(pin.aba(self.model, self.data, q, dq, tau))

    def kinetic_energy(self, q: object, dq: object) -> float:
        """½ q̇ᵀ M(q) q̇ [J] of the links."""
        q, dq = self.check_q(q), self.check_q(dq, "dq")
        return float(pin.computeKineticEnergy(self.model, self.data, q, dq))

    def potential_energy(self, q: object) -> float:
        """Gravitational potential energy of the links [J] (Pinocchio's convention)."""
        return float(pin.computePotentialEnergy(self.model, self.data, self.check_q(q)))

    def end_effector_position(self, q: object) -> np.ndarray:
        """Position of :attr:`ee_frame` in the world [m], shape ``(3,)``."""
        q = self.check_q(q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return np.array(self.data.oMf[self._ee_frame_id].translation)

    def end_effector_path(self, q_traj: np.ndarray) -> np.ndarray:
        """End-effector positions for each row of ``q_traj`` (shape ``(N, n)``) -> ``(N, 3)``."""
        return np.array([self.end_effector_position(q) for q in np.asarray(q_traj)])

    def __repr__(self) -> str:
        return f"Arm({self.name!r}, n_joints={self.n_joints}, joints={list(self.joint_names)})"


# ---------------------------------------------------------------------- loading
#: Largest URDF file read [bytes] (vendor files are well under 1 MiB).
MAX_URDF_BYTES = 32 * 1024 * 1024
#: example-robot-data names whose loader adds a free-flyer root although the robot is a desk
#: arm: loaded fixed-base, with a notice. Every other free-flyer robot is refused by name
#: ("floating base"); its URDF path loads it with the root fixed.
DESK_ARMS_ON_FREE_FLYER = frozenset({"so100", "so101"})

def erd_robots_dir() -> Path | None:
    """example-robot-data's ``share/example-robot-data/robots`` folder, or ``None``."""
    import sys

    for entry in sys.path:
        candidate = Path(entry, "../../../share/example-robot-data/robots")
        if candidate.is_dir():
            return candidate.resolve()
    return None


def _erd_loaders() -> dict[str, type]:
    try:
        from example_robot_data.robots_loader import ROBOTS
    except ImportError as exc:  # pragma: no cover - dependency of the package
        raise ModelError("example-robot-data-loaders is not installed") from exc
    return dict(ROBOTS)


def _load_robot_name(name: str) -> tuple[Path, tuple[str, ...], list[str]]:
    """An example-robot-data name -> its URDF file, package folder and notices (the file is
    found as its loader finds it, without building the loader's own model)."""
    robots = _erd_loaders()
    if name not in robots:
        arms = sorted(n for n, c in robots.items()
                      if not c.free_flyer or n in DESK_ARMS_ON_FREE_FLYER)
        raise ModelError(
            f"unknown robot name, and not a file either{did_you_mean(name, arms)}; the arms "
            f"example-robot-data knows (fixed base): {arms}",
            source=name,
            value=name,
        )
    cls = robots[name]
    notices = []
    if cls.free_flyer and name in DESK_ARMS_ON_FREE_FLYER:
        notices.append(f"example-robot-data builds '{name}' on a free-flyer joint; it is a "
                       "desk arm: loaded with its base fixed to the world")
    elif cls.free_flyer:
        raise ModelError(
            "floating base: example-robot-data builds it on a free-flyer joint (a humanoid, "
            "quadruped, drone or mobile base); cdm_arm handles fixed-base arms only (give the "
            "URDF file's path to simulate it with its root fixed to the world)",
            source=name,
            value=name,
        )
    if not cls.urdf_filename:
        raise ModelError(f"is described by an SDF file ({cls.sdf_filename}), not a URDF",
                         source=name, value=name)
    from example_robot_data.utils import getModelPath

    sub = Path(cls.path, cls.urdf_subpath, cls.urdf_filename)
    try:
        model_dir = Path(cls.model_path or getModelPath(str(sub))).resolve()
    except OSError as exc:
        raise ModelError(f"example-robot-data cannot find {sub}: {exc}", source=name) from exc
    aliases = [n for n, c in robots.items() if c is cls and n != name]
    if aliases and name not in cls.urdf_filename:
        better = sorted(n for n, c in robots.items()
                        if c.urdf_filename.startswith(name) and not c.free_flyer)
        notices.append(
            f"example-robot-data maps '{name}' to {cls.__name__}, the same loader as "
            f"{aliases}: this loads {cls.urdf_filename}, not a robot named '{name}'"
            + (f" (for one, use {better})" if better else ""))
    return model_dir / sub, (str(model_dir),), notices


def _joint_names(names: Iterable[str] | str, what: str) -> tuple[str, ...]:
    """``names`` as a tuple of joint names (one name given as a string is one name)."""
    if not isinstance(names, str | Iterable):
        raise ModelError(f"{what}: expected a joint name or a list of joint names, got "
                         f"{names!r}", field=what, value=names)
    names = (names,) if isinstance(names, str) else tuple(names)
    for name in names:
        if not isinstance(name, str):
            raise ModelError(f"{what}: joint names are strings, got {name!r}", field=what,
                             value=name)
    return names


def _package_dirs(dirs: Iterable[str | Path] | str | Path) -> tuple[str, ...]:
    if isinstance(dirs, str | Path):
        dirs = (dirs,)
    dirs = tuple(dirs) if isinstance(dirs, Iterable) else dirs
    if not isinstance(dirs, tuple) or not all(isinstance(d, str | Path) for d in dirs):
        raise ModelError(f"package_dirs must be a folder or a list of folders, got {dirs!r}",
                         field="package_dirs", value=dirs)
    out = []
    for d in dirs:
        if not Path(d).is_dir():
            raise ModelError("package folder not found", source=d, field="package_dirs",
                             value=str(d))
        out.append(str(Path(d).resolve()))
    return tuple(out)


def load_arm(
    source: str | Path,
    transmission: Transmission | CableRouting | Mapping[str, object] | str | Path | None = None,
    *,
    lock: Iterable[str] | str = (),
    keep: Iterable[str] | str = (),
    package_dirs: Iterable[str | Path] | str | Path = (),
    inertia: InertiaOptions | None = None,
) -> Arm:
    """Load a fixed-base arm.

    Args:
        source: A URDF file path (the sidecar ``<stem>.transmission.toml`` beside it is used
            when present) or an example-robot-data robot name (``"ur5"``, ``"panda"``, ...).
        transmission: Overrides the sidecar: a :class:`Transmission`, a path to a transmission
            TOML file, or a mapping ``{joint_name: {field: value}}``. Without it and without
            a sidecar, :meth:`Transmission.default_for` is used and a
            :class:`DefaultTransmissionWarning` says so.
        lock: Joint names to lock at 0 besides those of the end-effector rule.
        keep: Joint names the end-effector rule would lock, to simulate instead.
        package_dirs: Folders where ``package://`` mesh URIs are looked up first (then the
            URDF's folder and example-robot-data's share folder).
        inertia: How link inertias are made physical (:class:`~cdm_arm.link_inertia.
            InertiaOptions`): by default a triangle-inequality deficit up to 2 % of a link's
            largest moment is repaired to the nearest physical inertia, and no inertia is
            computed from geometry; every change is a notice.

    What the loader changes, by the rules of :mod:`cdm_arm.model.urdf_model` (gripper and finger
    joints locked: the Panda becomes 7 joints; continuous joints as unbounded revolute
    joints; [0, 0] limits dropped), is issued as :class:`ArmNotice` warnings and kept in
    :attr:`Arm.notices`; each missing mesh is a :class:`MissingMeshWarning`. The built model
    is checked by :mod:`cdm_arm.model.model_check` (physical moving bodies, M(q) positive definite).

    Raises:
        ModelError: the file is missing or malformed, the robot unknown or floating-base,
            a moving body is not physical, M(q) is singular, a mimic joint is left in the
            model, the transmission names unknown joints, misses some, or holds a bad value.
    """
    if not isinstance(source, str | Path):
        raise ModelError(f"source must be a URDF path or a robot name, got "
                         f"{type(source).__name__} {source!r}", field="source", value=source)
    if transmission is not None and not isinstance(transmission, Transmission | CableRouting
                                                   | Mapping | str | Path):
        raise ModelError(f"transmission must be a Transmission, a CableRouting, a transmission "
                         f"or routing file path or a "
                         f"mapping {{joint: {{field: value}}}}, got {type(transmission).__name__}"
                         f" {transmission!r}", source=source, field="transmission",
                         value=transmission)
    src = str(source)
    lock, keep = _joint_names(lock, "lock"), _joint_names(keep, "keep")
    extra_dirs = _package_dirs(package_dirs)
    erd = erd_robots_dir()
    looks_like_path = isinstance(source, Path) or src.endswith((".urdf", ".xml")) or "/" in src
    if looks_like_path:
        path = Path(src)
        text = read_text_file(path, "URDF", ModelError, limit=MAX_URDF_BYTES)
        summary = check_urdf_text(text, path)
        name, urdf_path, label = summary.robot_name, path.resolve(), path
        dirs = (*extra_dirs, str(path.parent), *([str(erd)] if erd else []))
        notices: list[str] = []
    else:
        urdf_path, erd_dirs, notices = _load_robot_name(src)
        text = read_text_file(urdf_path, "URDF", ModelError, limit=MAX_URDF_BYTES)
        summary = check_urdf_text(text, urdf_path)
        name, label, dirs = src, src, (*extra_dirs, *erd_dirs)
    notices += summary.notices
    options = InertiaOptions() if inertia is None else inertia
    text, fixes = physical_text(text, options, urdf_path, dirs, label, summary.inertials)
    notices += fixes
    built = build_model(text, summary, label, lock=lock, keep=keep)
    check_moving_bodies(built.model, label, options.repair)
    check_mass_matrix(built.model, label, inertials=summary.inertials,
                      from_geometry=options.from_geometry)
    notices += built.notices
    for line in notices:
        warnings.warn(f"{label}: {line}", ArmNotice, stacklevel=2)
    missing = list(missing_meshes(summary, urdf_path, dirs))
    if missing:
        what = ("mesh file not found: " + missing[0] if len(missing) == 1 else
                f"{len(missing)} mesh files not found: {missing[0]} and {len(missing) - 1} more")
        warnings.warn(MissingMeshWarning(
            f"{urdf_path}: {what} (dynamics are fine; a viewer draws capsules for those links"
            + ("; --verbose lists them)" if len(missing) > 1 else ")"), missing), stacklevel=2)
    if transmission is None and looks_like_path:
        sidecar = urdf_path.with_name(urdf_path.stem + ".transmission.toml")
        if sidecar.is_file():
            transmission = sidecar
    return Arm(
        built.model,
        name=name,
        source=str(label),
        urdf_path=urdf_path,
        package_dirs=dirs,
        locked_joints=built.locked,
        transmission=transmission,
        unbounded_joints=built.unbounded,
        merged_links=built.merged_links,
        notices=tuple(notices),
    )
