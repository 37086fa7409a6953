"""Per-joint cable transmission: motor inertia and damping, cable stiffness and damping, friction.

SPEC section 1 (paper eqs. 1-3)::

    J θ̈ + d_m θ̇ = τ_m − τ_s,        τ_s = d_s (θ̇ − q̇) + k_s (θ − q),
    f_r(q̇) = F_v q̇ + F_c tanh(q̇ / v_s)   (link-side friction)

A transmission file is TOML with one table per joint, keyed by joint name::

    [joints.shoulder]
    motor_inertia = 0.5        # J   [kg·m²]
    ...
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from ..errors import ModelError, read_toml

__all__ = ["Transmission", "FIELDS", "DEFAULT_CABLE_FREQUENCY_HZ", "DEFAULT_CABLE_DAMPING_RATIO"]

#: Field name -> (unit, strictly positive required?)
FIELDS: dict[str, tuple[str, bool]] = {
    "motor_inertia": ("kg·m²", True),
    "motor_damping": ("N·m·s/rad", False),
    "cable_damping": ("N·m·s/rad", False),
    "cable_stiffness": ("N·m/rad", True),
    "viscous_friction": ("N·m·s/rad", False),
    "coulomb_friction": ("N·m", False),
    "coulomb_velocity": ("rad/s", True),
}

#: Default rule (see :meth:`Transmission.default_for`): cable mode of each joint in [Hz].
DEFAULT_CABLE_FREQUENCY_HZ = 30.0
#: Default rule: damping ratio of each joint's cable mode.
DEFAULT_CABLE_DAMPING_RATIO = 0.3


def _as_joint_array(value: object, n: int, name: str, source: object) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ModelError(
            f"expected one value per joint, shape ({n},), got shape {arr.shape}",
            source=source,
            field=name,
            value=value,
        )
    return arr


@dataclass(frozen=True, eq=False)
class Transmission:
    """Cable transmission parameters, one entry per joint (arrays of shape ``(n_joints,)``).

    Attributes:
        joint_names: Joint names, in the order of the arrays (the arm's order).
        motor_inertia: J, motor rotor inertia reflected to the joint [kg·m²], > 0.
        motor_damping: d_m, motor viscous damping [N·m·s/rad], >= 0.
        cable_damping: d_s, cable damping [N·m·s/rad], >= 0.
        cable_stiffness: k_s, cable stiffness [N·m/rad], > 0.
        viscous_friction: F_v, link-side viscous friction [N·m·s/rad], >= 0.
        coulomb_friction: F_c, link-side Coulomb friction level [N·m], >= 0.
        coulomb_velocity: v_s, velocity scale of the smooth Coulomb term tanh(q̇/v_s) [rad/s], > 0.
        source: Where the values came from (a path, ``"mapping"`` or ``"default"``).
    """

    joint_names: tuple[str, ...]
    motor_inertia: np.ndarray
    motor_damping: np.ndarray
    cable_damping: np.ndarray
    cable_stiffness: np.ndarray
    viscous_friction: np.ndarray
    coulomb_friction: np.ndarray
    coulomb_velocity: np.ndarray
    source: str = "mapping"

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        for name, (_unit, positive) in FIELDS.items():
            arr = _as_joint_array(getattr(self, name), n, name, self.source)
            for i, v in enumerate(arr.tolist()):  # plain floats in messages
                joint = self.joint_names[i]
                if not math.isfinite(v):
                    raise ModelError(
                        f"value {v!r} is not finite", source=self.source, joint=joint,
                        field=name, value=v,
                    )
                if positive and v <= 0.0:
                    raise ModelError(
                        f"value {v!r} must be > 0 ({FIELDS[name][0]})", source=self.source,
                        joint=joint, field=name, value=v,
                    )
                if not positive and v < 0.0:
                    raise ModelError(
                        f"value {v!r} must be >= 0 ({FIELDS[name][0]})", source=self.source,
                        joint=joint, field=name, value=v,
                    )
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def as_dict(self) -> dict[str, dict[str, float]]:
        """``{joint_name: {field: value}}``, the layout of a transmission file."""
        return {
            j: {name: float(getattr(self, name)[i]) for name in FIELDS}
            for i, j in enumerate(self.joint_names)
        }

    def replace(self, **changes: object) -> Transmission:
        """A copy with some fields replaced (arrays or scalars), validated again."""
        kw = {f.name: getattr(self, f.name) for f in fields(self)}
        kw.update(changes)
        return Transmission(**kw)  # type: ignore[arg-type]

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_mapping(
        cls, mapping: Mapping[str, object], joint_names: Sequence[str], source: str = "mapping"
    ) -> Transmission:
        """Build from ``{joint_name: {field: value}}`` (optionally under a ``"joints"`` key).

        Every joint of the arm must be present, no unknown joint or field is accepted.
        """
        if "joints" in mapping and isinstance(mapping["joints"], Mapping):
            extra = sorted(set(mapping) - {"joints", "description"})
            if extra:
                raise ModelError(f"unknown top-level key(s) {extra}", source=source, value=extra)
            mapping = mapping["joints"]  # type: ignore[assignment]
        joint_names = tuple(joint_names)
        unknown = [j for j in mapping if j not in joint_names]
        if unknown:
            raise ModelError(
                f"names unknown joint(s) {unknown}; the arm's joints are {list(joint_names)}",
                source=source, joint=unknown[0], value=unknown,
            )
        missing = [j for j in joint_names if j not in mapping]
        if missing:
            raise ModelError(
                f"misses joint(s) {missing}: every joint needs a transmission entry",
                source=source, joint=missing[0], value=missing,
            )
        values: dict[str, list[float]] = {name: [] for name in FIELDS}
        for j in joint_names:
            entry = mapping[j]
            if not isinstance(entry, Mapping):
                raise ModelError(
                    f"entry must be a table of fields, got {type(entry).__name__}",
                    source=source, joint=j, value=entry,
                )
            bad = sorted(set(entry) - set(FIELDS))
            if bad:
                raise ModelError(
                    f"unknown field(s) {bad}; allowed: {list(FIELDS)}", source=source, joint=j,
                    field=bad[0], value=bad,
                )
            for name in FIELDS:
                if name not in entry:
                    raise ModelError("missing field", source=source, joint=j, field=name)
                v = entry[name]
                if isinstance(v, bool) or not isinstance(v, int | float):
                    raise ModelError(
                        f"expected a number, got {type(v).__name__} {v!r}", source=source,
                        joint=j, field=name, value=v,
                    )
                values[name].append(float(v))
        return cls(joint_names=joint_names, source=source, **values)  # type: ignore[arg-type]

    @classmethod
    def from_toml(cls, path: str | Path, joint_names: Sequence[str]) -> Transmission:
        """Read a transmission file (see the module docstring for the layout)."""
        path = Path(path)
        data = read_toml(path, "transmission", ModelError)
        if "joints" not in data:
            raise ModelError("missing the [joints.<name>] tables", source=path, field="joints")
        return cls.from_mapping(data, joint_names, source=str(path))

    @classmethod
    def default_for(
        cls,
        joint_names: Sequence[str],
        link_inertia: np.ndarray,
        frequency_hz: float = DEFAULT_CABLE_FREQUENCY_HZ,
        damping_ratio: float = DEFAULT_CABLE_DAMPING_RATIO,
        source: str = "default",
    ) -> Transmission:
        """The default transmission of an arm that comes without one.

        Rule, per joint i, with m_i the link-side inertia ``link_inertia[i]`` (floored at
        1e-3 kg·m²): for an arm loaded alone M_ii(q_neutral), at the neutral configuration;
        in a scenario the largest M_ii over the poses of the run
        (:func:`cdm_arm.run_poses.move_poses`), so that an arm upright at q = 0 that folds
        during the move gets the motor its move needs:

        - motor inertia J_i = m_i (inertia matched to the link);
        - the cable mode, the two inertias J_i and m_i in series (reduced inertia
          m_r = J_i m_i / (J_i + m_i)), is placed at ``frequency_hz`` (default 30 Hz):
          k_s,i = (2π f)² m_r;
        - cable damping gives that mode the damping ratio ``damping_ratio`` (default 0.3):
          d_s,i = 2 ζ (2π f) m_r;
        - motor damping d_m,i = 0.1 J_i [N·m·s/rad] (a 10 s motor time constant);
        - no link friction (F_v = F_c = 0, v_s = 0.01 rad/s).
        """
        m = np.maximum(np.asarray(link_inertia, dtype=float), 1e-3)
        omega = 2.0 * math.pi * frequency_hz
        motor_inertia = m.copy()
        reduced = motor_inertia * m / (motor_inertia + m)
        return cls(
            joint_names=tuple(joint_names),
            motor_inertia=motor_inertia,
            motor_damping=0.1 * motor_inertia,
            cable_damping=2.0 * damping_ratio * omega * reduced,
            cable_stiffness=omega**2 * reduced,
            viscous_friction=np.zeros_like(m),
            coulomb_friction=np.zeros_like(m),
            coulomb_velocity=np.full_like(m, 0.01),
            source=source,
        )
