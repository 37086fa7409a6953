"""A cable transmission described by its routing: m motors, c cables, n joints (issue 26).

Each cable j runs from a motor pulley over pulleys of constant radius on the joints it
crosses. With θ the motor angles [rad] and q the joint angles [rad]::

    δ   = B θ − R q                   stretch of each cable [m]       (c,)
    s   = k ∘ δ + d ∘ δ̇ + t_0         tension law of each cable [N]  (c,)
    t_j = s_j          closed cable (bilateral: it pushes as well as pulls, today's model)
    t_j = max(0, s_j)  open cable (it only pulls: slack when s_j <= 0)
    τ_s = Rᵀ t                        joint torque of the cables [N·m]
    J θ̈ + d_m θ̇ = u − Bᵀ t           motors [N·m]

R (c × n, the *routing matrix*) holds the signed pulley radii [m]: a positive R_ji means that
tension in cable j turns joint i in the positive direction, and that cable j is reeled in by
R_ji q_i as joint i turns. B (c × m, the *motor map*) holds the motor pulley radii [m]: cable j
is wound on motor ``motor(j)`` with radius B_j,motor(j). t_0 is the cable's pretension offset:
the tension at zero stretch (0 for every cable unless a file says otherwise; the pretension
the controller keeps is ``pretension``, a target of the tension distribution).

Today's per-joint transmission (:class:`~.transmission.Transmission`) is the case of one closed
cable per joint, R = B = I, k = k_s, d = d_s: :meth:`CableRouting.from_transmission` builds it,
:attr:`CableRouting.is_identity_closed` recognises it, and the scenario and plant code then run
today's :class:`~cdm_arm.plant.flexible.FlexiblePlant` on the per-joint transmission unchanged.

A routing is *controllable* when every joint torque τ can be made by tensions that respect
every open cable's t_j > 0: the cone spanned by the columns of Rᵀ of the open cables and by
± those of the closed cables is all of Rⁿ. Equivalently (positive spanning): rank R = n and
Rᵀ h = 0 for some h with h_j > 0 on every open cable. The check solves that with
``scipy.optimize.linprog`` (max s subject to Rᵀ h = 0, s <= h_j <= 1 on open cables).

The file format (a TOML sidecar like the transmission file; ``docs/scenario.md``)::

    description = "..."
    [joints.shoulder]            # link friction, per joint (all three optional, default 0/0/0.01)
    viscous_friction = 0.01
    [motors.m1]
    inertia = 0.25               # J   [kg·m²] > 0
    damping = 0.05               # d_m [N·m·s/rad] >= 0
    [cables.c1]
    motor = "m1"
    motor_radius = 0.05          # B   [m] > 0
    routing = { shoulder = 0.05, elbow = 0.0 }   # row of R [m]; absent joints are 0
    stiffness = 4.0e6            # k [N/m] > 0
    damping = 1.0e4              # d [N·s/m] >= 0
    kind = "open"                # "open" (tension only) or "closed" (bilateral)
    pretension = 50.0            # [N], the distribution's target (open: within the bounds)
    tension_min = 5.0            # [N], open: >= 0; closed: any (default -inf)
    tension_max = 2000.0         # [N], > tension_min (default inf)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ModelError, read_toml
from ._routing_file import CABLE_FIELDS, FRICTION_FIELDS, MOTOR_FIELDS, parse_routing
from .transmission import Transmission

__all__ = ["CableRouting", "UncontrollableRouting", "is_routing_file", "CABLE_FIELDS",
           "MOTOR_FIELDS", "FRICTION_FIELDS"]

#: Rank tolerance of the routing matrix (relative to its largest singular value).
RANK_RTOL = 1e-9
#: Smallest margin s of the positive null vector (h normalised to max 1) that counts as > 0.
SPAN_MARGIN = 1e-9


class UncontrollableRouting(ModelError):
    """A routing that cannot make every joint torque with tensions the cables can carry.

    Attributes:
        reason: Why (rank deficiency and the joints concerned, or no positive null vector).
    """

    def __init__(self, reason: str, *, source: object = None) -> None:
        super().__init__(f"routing refused: {reason}", source=source, field="cables")
        self.reason = reason


def is_routing_file(data: Mapping[str, object]) -> bool:
    """Whether parsed TOML is a routing file (it has ``[cables.*]`` tables)."""
    return "cables" in data


def _frozen(a: object, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.array(a, dtype=float).reshape(shape)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class CableRouting:
    """A routed cable transmission (module docstring for the equations).

    Attributes:
        joint_names: The arm's joints, the columns of R (n).
        motor_names: Motor names (m).
        cable_names: Cable names (c), the rows of R and B.
        routing: R, shape (c, n), signed pulley radii [m].
        motor_map: B, shape (c, m), motor pulley radii [m] (one non-zero per row).
        stiffness: k per cable [N/m], > 0.
        damping: d per cable [N·s/m], >= 0.
        open: per cable, True for an open (tension-only) cable.
        pretension: the tension the distribution aims at [N].
        tension_min, tension_max: tension bounds [N] (open: 0 <= min < max).
        tension_offset: t_0, the tension at zero stretch [N] (default 0).
        motor_inertia, motor_damping: J [kg·m²] > 0 and d_m [N·m·s/rad] >= 0 per motor.
        viscous_friction, coulomb_friction, coulomb_velocity: link friction per joint.
        source: Where the values came from.
    """

    joint_names: tuple[str, ...]
    motor_names: tuple[str, ...]
    cable_names: tuple[str, ...]
    routing: np.ndarray
    motor_map: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    open: np.ndarray
    pretension: np.ndarray
    tension_min: np.ndarray
    tension_max: np.ndarray
    motor_inertia: np.ndarray
    motor_damping: np.ndarray
    viscous_friction: np.ndarray
    coulomb_friction: np.ndarray
    coulomb_velocity: np.ndarray
    tension_offset: np.ndarray | None = None
    source: str = "mapping"
    _null: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        n, m, c = len(self.joint_names), len(self.motor_names), len(self.cable_names)
        src = self.source
        if c < n:
            raise UncontrollableRouting(f"{c} cable(s) cannot drive {n} joints", source=src)
        object.__setattr__(self, "routing", _frozen(self.routing, (c, n)))
        object.__setattr__(self, "motor_map", _frozen(self.motor_map, (c, m)))
        if self.tension_offset is None:
            object.__setattr__(self, "tension_offset", np.zeros(c))
        for name, size in (("stiffness", c), ("damping", c), ("pretension", c),
                           ("tension_min", c), ("tension_max", c), ("tension_offset", c),
                           ("motor_inertia", m), ("motor_damping", m),
                           ("viscous_friction", n), ("coulomb_friction", n),
                           ("coulomb_velocity", n)):
            object.__setattr__(self, name, _frozen(np.broadcast_to(
                np.asarray(getattr(self, name), dtype=float), (size,)), (size,)))
        op = np.array(self.open, dtype=bool).reshape(c)
        op.setflags(write=False)
        object.__setattr__(self, "open", op)
        self._check_values()
        object.__setattr__(self, "_null", self._check_controllable())

    # ------------------------------------------------------------------ checks
    def _check_values(self) -> None:
        src = self.source

        def bad(owner: str, name: str, fld: str, v: float, why: str) -> ModelError:
            return ModelError(f"value {v!r} {why}", source=src, field=f"{owner}.{name}.{fld}",
                              value=v)

        if not np.all(np.isfinite(self.routing)):
            raise ModelError("routing radii must be finite [m]", source=src, field="routing")
        for j, cable in enumerate(self.cable_names):
            row = self.motor_map[j]
            if np.count_nonzero(row) != 1 or not np.isfinite(row).all() or row.sum() <= 0:
                raise bad("cables", cable, "motor_radius", float(row.sum()),
                          "must be one finite radius > 0 [m] on one motor")
            for fld, positive in (("stiffness", True), ("damping", False)):
                v = float(getattr(self, fld)[j])
                if not math.isfinite(v) or (v <= 0 if positive else v < 0):
                    raise bad("cables", cable, fld, v, "must be finite and " + (
                        "> 0" if positive else ">= 0") + f" [{CABLE_FIELDS[fld][0]}]")
            lo, hi = float(self.tension_min[j]), float(self.tension_max[j])
            pre, off = float(self.pretension[j]), float(self.tension_offset[j])
            if math.isnan(lo) or math.isnan(hi) or not lo < hi:
                raise bad("cables", cable, "tension_max", hi,
                          f"must be > tension_min = {lo!r} [N]")
            if self.open[j] and not (0.0 <= lo and math.isfinite(lo)):
                raise bad("cables", cable, "tension_min", lo,
                          "must be finite and >= 0 [N] on an open cable")
            if not (math.isfinite(pre) and lo <= pre <= hi):
                raise bad("cables", cable, "pretension", pre,
                          f"must lie within [tension_min, tension_max] = [{lo!r}, {hi!r}] [N]")
            if not math.isfinite(off):
                raise bad("cables", cable, "tension_offset", off, "must be finite [N]")
        for i, motor in enumerate(self.motor_names):
            if not np.any(self.motor_map[:, i]):
                raise ModelError("drives no cable: every motor needs one", source=src,
                                 field=f"motors.{motor}")
            J, dm = float(self.motor_inertia[i]), float(self.motor_damping[i])
            if not (math.isfinite(J) and J > 0):
                raise bad("motors", motor, "inertia", J, "must be finite and > 0 [kg·m²]")
            if not (math.isfinite(dm) and dm >= 0):
                raise bad("motors", motor, "damping", dm, "must be finite and >= 0")
        for name, (unit, _d) in FRICTION_FIELDS.items():
            for i, v in enumerate(getattr(self, name).tolist()):
                strict = name == "coulomb_velocity"
                if not (math.isfinite(v) and (v > 0 if strict else v >= 0)):
                    raise bad("joints", self.joint_names[i], name, v,
                              f"must be finite and {'> 0' if strict else '>= 0'} [{unit}]")

    def _check_controllable(self) -> np.ndarray:
        """The positive null vector h of Rᵀ (h_j > 0 on open cables, max |h| = 1), or an empty
        array when Rᵀ is square; raises :class:`UncontrollableRouting` with the reason."""
        from scipy.optimize import linprog

        R = self.routing
        n, c = R.shape[1], R.shape[0]
        sv = np.linalg.svd(R, compute_uv=False)
        rank = int(np.sum(sv > RANK_RTOL * max(sv[0], 1e-300)))
        if rank < n:
            _u, _s, vt = np.linalg.svd(R)
            lost = vt[-1]
            joints = [self.joint_names[i] for i in np.flatnonzero(np.abs(lost) > 1e-6)]
            raise UncontrollableRouting(
                f"the routing matrix has rank {rank} < {n} joints: joint motion along "
                f"{np.round(lost, 6).tolist()} (joints {joints}) changes no cable length",
                source=self.source)
        if not self.open.any():
            return np.zeros(c)
        if c == n:
            raise UncontrollableRouting(
                f"{c} cables for {n} joints with open cable(s) "
                f"{[self.cable_names[j] for j in np.flatnonzero(self.open)]}: an open cable "
                "only pulls, so n open cables cannot make both signs of torque (n+1 or 2n "
                "cables are needed)", source=self.source)
        # max s  s.t.  Rᵀ h = 0,  s <= h_j <= 1 (open),  -1 <= h_j <= 1 (closed),  s <= 1
        cost = np.zeros(c + 1)
        cost[-1] = -1.0
        a_eq = np.hstack([R.T, np.zeros((n, 1))])
        op = np.flatnonzero(self.open)
        a_ub = np.zeros((op.size, c + 1))
        a_ub[np.arange(op.size), op] = -1.0
        a_ub[:, -1] = 1.0
        bounds = [(0.0 if o else -1.0, 1.0) for o in self.open] + [(None, 1.0)]
        res = linprog(cost, A_ub=a_ub, b_ub=np.zeros(op.size), A_eq=a_eq, b_eq=np.zeros(n),
                      bounds=bounds, method="highs")
        if res.status != 0 or -res.fun <= SPAN_MARGIN:
            raise UncontrollableRouting(
                "no set of positive tensions in the open cables "
                f"{[self.cable_names[j] for j in op]} balances to zero joint torque "
                "(Rᵀ has no null vector positive on every open cable): some joint "
                "torque direction needs a cable to push", source=self.source)
        h = np.array(res.x[:c])
        return h / np.max(np.abs(h))

    # ------------------------------------------------------------------ properties
    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_motors(self) -> int:
        return len(self.motor_names)

    @property
    def n_cables(self) -> int:
        return len(self.cable_names)

    @property
    def null_vector(self) -> np.ndarray:
        """A null vector h of Rᵀ, positive on the open cables (zeros if none is needed)."""
        return np.array(self._null)

    @property
    def is_identity_closed(self) -> bool:
        """One closed cable per joint, R = B = I, zero tension offset: today's per-joint
        transmission exactly (:meth:`to_transmission`)."""
        n = self.n_joints
        eye = np.eye(n)
        return (self.n_cables == n and self.n_motors == n and not self.open.any()
                and np.array_equal(self.routing, eye) and np.array_equal(self.motor_map, eye)
                and not self.tension_offset.any())

    def tensions(self, delta: np.ndarray, ddelta: np.ndarray) -> np.ndarray:
        """t(δ, δ̇) [N], shape (..., c): the tension law with the open cables clipped at 0."""
        s = self.stiffness * delta + self.damping * ddelta + self.tension_offset
        return np.where(self.open, np.maximum(s, 0.0), s)

    # ------------------------------------------------------------------ conversions
    def to_transmission(self) -> Transmission:
        """The per-joint transmission of the taut, quasi-static cables (exact for an
        identity, closed routing): k_s = diag(Rᵀ K R), d_s = diag(Rᵀ D R), motor inertia and
        damping reflected through each cable, J_i = Σ_j (R_ji / b_j)² J_motor(j)."""
        R = self.routing
        b = self.motor_map.sum(axis=1)
        motor = np.argmax(self.motor_map != 0, axis=1)
        ratio2 = (R / b[:, None]) ** 2
        if self.is_identity_closed:
            J, dm = self.motor_inertia, self.motor_damping
            ks, ds = self.stiffness, self.damping
        else:
            J = ratio2.T @ self.motor_inertia[motor]
            dm = ratio2.T @ self.motor_damping[motor]
            ks = np.einsum("ji,j,ji->i", R, self.stiffness, R)
            ds = np.einsum("ji,j,ji->i", R, self.damping, R)
        return Transmission(joint_names=self.joint_names, motor_inertia=J, motor_damping=dm,
                            cable_damping=ds, cable_stiffness=ks,
                            viscous_friction=self.viscous_friction,
                            coulomb_friction=self.coulomb_friction,
                            coulomb_velocity=self.coulomb_velocity, source=self.source)

    @classmethod
    def from_transmission(cls, tr: Transmission) -> CableRouting:
        """Today's per-joint transmission as a routing: one closed cable and one motor per
        joint (named after it), R = B = I, no tension bounds."""
        n = tr.n_joints
        names = tuple(tr.joint_names)
        return cls(joint_names=names, motor_names=names, cable_names=names,
                   routing=np.eye(n), motor_map=np.eye(n), stiffness=tr.cable_stiffness,
                   damping=tr.cable_damping, open=np.zeros(n, bool), pretension=np.zeros(n),
                   tension_min=np.full(n, -np.inf), tension_max=np.full(n, np.inf),
                   motor_inertia=tr.motor_inertia, motor_damping=tr.motor_damping,
                   viscous_friction=tr.viscous_friction, coulomb_friction=tr.coulomb_friction,
                   coulomb_velocity=tr.coulomb_velocity, source=tr.source)

    @classmethod
    def from_toml(cls, path: str | Path, joint_names: Sequence[str]) -> CableRouting:
        """Read a routing file (layout in the module docstring)."""
        path = Path(path)
        data = read_toml(path, "cable routing", ModelError)
        return cls.from_mapping(data, joint_names, source=str(path))

    @classmethod
    def from_mapping(cls, data: Mapping[str, object], joint_names: Sequence[str],
                     source: str = "mapping") -> CableRouting:
        """Build from the parsed file: ``{"motors": {...}, "cables": {...}, "joints": {...}}``.
        Unknown keys, joints, motors and fields are refused by name."""
        return cls(**parse_routing(data, tuple(joint_names), source))  # type: ignore[arg-type]
