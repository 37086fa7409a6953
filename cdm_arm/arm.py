"""Any fixed-base URDF arm on Pinocchio: the rigid-link dynamics M(q), C(q, q̇), g(q).

:func:`load_arm` takes a URDF path or an example-robot-data robot name and returns an
:class:`Arm`. Every dynamic quantity comes from Pinocchio (CRBA, RNEA, ABA); none is
hand-written here.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pinocchio as pin

from .errors import ModelError
from .transmission import Transmission
from .urdf_check import UrdfSummary, check_urdf_text

__all__ = ["Arm", "load_arm", "DefaultTransmissionWarning", "LOCKED_JOINT_PATTERN"]

#: Joints whose name matches this pattern (gripper and finger joints) are locked out of the
#: model at their neutral position.
LOCKED_JOINT_PATTERN = re.compile(r"finger|gripper", re.IGNORECASE)


class DefaultTransmissionWarning(UserWarning):
    """The arm came without a transmission; the documented default rule was used."""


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
        transmission: Transmission | Mapping[str, object] | str | Path | None = None,
    ) -> None:
        self.model = model
        self.data = model.createData()
        self.name = name
        self.source = source
        self.urdf_path = Path(urdf_path)
        self.package_dirs = tuple(package_dirs)
        self.locked_joints = tuple(locked_joints)
        self.joint_names: tuple[str, ...] = tuple(model.names[1:])
        self.n_joints = model.nv
        self.lower_limits = np.array(model.lowerPositionLimit, dtype=float)
        self.upper_limits = np.array(model.upperPositionLimit, dtype=float)
        body_frames = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
        self.ee_frame = body_frames[-1] if body_frames else model.frames[-1].name
        self._ee_frame_id = model.getFrameId(self.ee_frame)
        self.transmission = self._resolve_transmission(transmission)

    # ------------------------------------------------------------------ transmission
    def _resolve_transmission(
        self, transmission: Transmission | Mapping[str, object] | str | Path | None
    ) -> Transmission:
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
        )

    def with_payload(self, payload: float = 0.0, mass_scale: float = 1.0) -> Arm:
        """A new arm whose link masses and inertias are scaled by ``mass_scale`` and with a
        point ``payload`` [kg] at the end-effector frame. The transmission is kept."""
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
            point = pin.Inertia(payload, frame.placement.translation, np.zeros((3, 3)))
            model.inertias[frame.parentJoint] = model.inertias[frame.parentJoint] + point
        return Arm(
            model,
            name=self.name,
            source=self.source,
            urdf_path=self.urdf_path,
            package_dirs=self.package_dirs,
            locked_joints=self.locked_joints,
            transmission=self.transmission,
        )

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
def _build_model(text: str, source: object) -> pin.Model:
    try:
        return pin.buildModelFromXML(text)
    except Exception as exc:  # Pinocchio raises bare RuntimeError/ValueError: re-raise as ours
        raise ModelError(f"Pinocchio cannot build a model: {exc}", source=source) from exc


def _fixed_base_reduced(model: pin.Model, source: object) -> tuple[pin.Model, tuple[str, ...]]:
    for jid in range(1, model.njoints):
        joint = model.joints[jid]
        kind = joint.shortname()
        name = model.names[jid]
        if kind in ("JointModelFreeFlyer", "JointModelPlanar", "JointModelSpherical"):
            raise ModelError(
                f"floating-base or multi-DOF joint ({kind}) is not supported: "
                "cdm_arm handles fixed-base arms with 1-DOF joints",
                source=source,
                joint=name,
                value=kind,
            )
        if joint.nq != joint.nv:
            raise ModelError(
                f"continuous (unbounded) joint ({kind}) is not supported: give it limits "
                "(type 'revolute') in the URDF",
                source=source,
                joint=name,
                value=kind,
            )
    locked = tuple(n for n in model.names[1:] if LOCKED_JOINT_PATTERN.search(n))
    if locked:
        ids = [model.getJointId(n) for n in locked]
        model = pin.buildReducedModel(model, ids, pin.neutral(model))
    if model.nv == 0:
        raise ModelError("the arm has no actuated joint", source=source)
    return model, locked


def _load_robot_name(name: str) -> tuple[str, Path, tuple[str, ...]]:
    try:
        from example_robot_data.robots_loader import ROBOTS
    except ImportError as exc:  # pragma: no cover - dependency of the package
        raise ModelError("example-robot-data-loaders is not installed", source=name) from exc
    if name not in ROBOTS:
        raise ModelError(
            f"unknown robot name (not a file either); example-robot-data knows {sorted(ROBOTS)}",
            source=name,
            value=name,
        )
    loader_cls = ROBOTS[name]
    if loader_cls.free_flyer:
        raise ModelError(
            "is a floating-base robot; cdm_arm handles fixed-base arms only",
            source=name,
            value=name,
        )
    try:
        loader = loader_cls()
    except Exception as exc:
        raise ModelError(f"example-robot-data failed to load it: {exc}", source=name) from exc
    urdf_path = Path(loader.df_path).resolve()
    return name, urdf_path, (str(Path(loader.model_path).resolve()),)


def load_arm(
    source: str | Path,
    transmission: Transmission | Mapping[str, object] | str | Path | None = None,
) -> Arm:
    """Load a fixed-base arm.

    Args:
        source: A URDF file path (the sidecar ``<stem>.transmission.toml`` beside it is used
            when present) or an example-robot-data robot name (``"ur5"``, ``"panda"``, ...).
        transmission: Overrides the sidecar: a :class:`Transmission`, a path to a transmission
            TOML file, or a mapping ``{joint_name: {field: value}}``. Without it and without
            a sidecar, :meth:`Transmission.default_for` is used and a
            :class:`DefaultTransmissionWarning` says so.

    Gripper and finger joints (names matching :data:`LOCKED_JOINT_PATTERN`) are locked at
    their neutral position: the Panda becomes 7 joints.

    Raises:
        ModelError: the file is missing or malformed, the robot unknown or floating-base,
            the transmission names unknown joints, misses some, or holds a bad value.
    """
    src = str(source)
    looks_like_path = isinstance(source, Path) or src.endswith((".urdf", ".xml")) or "/" in src
    if looks_like_path:
        path = Path(src)
        if not path.is_file():
            raise ModelError("URDF file not found", source=path, value=src)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ModelError(f"cannot read URDF file: {exc}", source=path) from exc
        summary: UrdfSummary = check_urdf_text(text, path)
        name, urdf_path, package_dirs = summary.robot_name, path.resolve(), (str(path.parent),)
        src = str(path)
    else:
        name, urdf_path, package_dirs = _load_robot_name(src)
        text = urdf_path.read_text(encoding="utf-8")
        check_urdf_text(text, urdf_path)
        src = name
    model, locked = _fixed_base_reduced(_build_model(text, urdf_path), src)
    if transmission is None and looks_like_path:
        sidecar = urdf_path.with_name(urdf_path.stem + ".transmission.toml")
        if sidecar.is_file():
            transmission = sidecar
    return Arm(
        model,
        name=name,
        source=src,
        urdf_path=urdf_path,
        package_dirs=package_dirs,
        locked_joints=locked,
        transmission=transmission,
    )
