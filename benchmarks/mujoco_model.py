"""The MuJoCo model of a cdm_arm plant, built from the arm's own Pinocchio model and
transmission (issue 25): the same ODE as :class:`cdm_arm.FlexiblePlant`, so that MuJoCo's
integrators can be timed against ours on equal terms (``benchmarks/mujoco_compare.py``).

What each term of the plant becomes (SPEC section 1, ``cdm_arm/plant/flexible.py``)::

    links M(q) q̈ + C q̇ + g       one body per Pinocchio joint: its placement at q = 0, the
                                  joint's axis, Pinocchio's inertia (mass, centre of mass,
                                  rotational inertia at the centre of mass)
    motor J θ̈ + d_m θ̇             one rotor body per motor, a hinge on the world at its centre of
                                  mass with rotational inertia J (so gravity does no work on it)
                                  and joint damping d_m
    cable τ_s = k_s (θ − q) + d_s (θ̇ − q̇)
                                  a fixed tendon of length θ − q (coefficients +1, −1), stiffness
                                  k_s, damping d_s, rest length 0
    friction F_v q̇ + F_c tanh(q̇ / v_s)
                                  F_v: joint damping; F_c tanh: a compiled ``mjcb_passive`` that
                                  subtracts it from ``qfrc_passive`` (installed only where some
                                  F_c ≠ 0)
    τ_m, τ_d                      ``qfrc_applied``: +τ_m on the rotor, −τ_d on the link

Contacts and constraints are off (the plant has none). :func:`check_accelerations` compares
MuJoCo's q̈, θ̈ with ``FlexiblePlant.derivative`` on random states.

MuJoCo is the optional extra ``bench`` (``pip install -e '.[bench]'``); this module imports it
only inside its functions.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from cdm_arm import FlexiblePlant
from cdm_arm.model.arm import Arm

__all__ = ["MujocoPlant", "build_mjcf", "load_mujoco", "check_accelerations", "MISSING"]

#: What a script prints when MuJoCo is not installed.
MISSING = ("MuJoCo is not installed: it is the optional extra 'bench' "
           "(.venv/bin/python -m pip install -e '.[bench]')")

_AXES = {"RX": (1.0, 0.0, 0.0), "RY": (0.0, 1.0, 0.0), "RZ": (0.0, 0.0, 1.0)}


def _f(v: Any) -> str:
    """Numbers at full precision (repr of a float round-trips)."""
    return " ".join(repr(float(x)) for x in np.ravel(v))


def _axis(joint: Any) -> np.ndarray:
    """The hinge axis of a Pinocchio revolute joint, in its own frame."""
    short = joint.shortname()
    for key, ax in _AXES.items():
        if short.endswith(key):
            return np.array(ax)
    if short == "JointModelRevoluteUnaligned":
        return np.asarray(joint.extract().axis, dtype=float)
    raise ValueError(f"joint type {short}: only revolute joints (one angle, nq = nv = 1) "
                     "have a MuJoCo hinge here")


def build_mjcf(arm: Arm, timestep: float = 1e-3, integrator: str = "RK4") -> str:
    """MJCF text of ``arm`` with its transmission (see the module docstring).

    Args:
        arm: The arm (Pinocchio model, ``arm.transmission``).
        timestep: MuJoCo's step [s].
        integrator: ``"RK4"``, ``"implicitfast"``, ``"implicit"`` or ``"Euler"``.
    """
    model = arm.model
    tr = arm.transmission
    if model.nq != model.nv or model.nv != arm.n_joints:
        raise ValueError(f"{arm.name}: nq = {model.nq}, nv = {model.nv}: only revolute "
                         "joints (one angle each) are mapped to MuJoCo")
    children: dict[int, list[int]] = {}
    for i in range(1, model.njoints):
        children.setdefault(model.parents[i], []).append(i)

    def body(i: int, depth: int) -> list[str]:
        pad = "  " * depth
        M = model.jointPlacements[i]
        quat = pin.Quaternion(M.rotation)
        inertia = model.inertias[i]
        Ic = inertia.inertia
        full = [Ic[0, 0], Ic[1, 1], Ic[2, 2], Ic[0, 1], Ic[0, 2], Ic[1, 2]]
        lines = [
            f'{pad}<body name="link_{i}" pos="{_f(M.translation)}" '
            f'quat="{_f([quat.w, quat.x, quat.y, quat.z])}">',
            f'{pad}  <joint name="q_{i}" type="hinge" axis="{_f(_axis(model.joints[i]))}" '
            f'damping="{_f(tr.viscous_friction[i - 1])}"/>',
            f'{pad}  <inertial pos="{_f(inertia.lever)}" mass="{_f(inertia.mass)}" '
            f'fullinertia="{_f(full)}"/>',
        ]
        for c in children.get(i, []):
            lines += body(c, depth + 1)
        return lines + [f"{pad}</body>"]

    links = []
    for c in children.get(0, []):
        links += body(c, 2)
    rotors, tendons = [], []
    for j in range(arm.n_joints):
        J = tr.motor_inertia[j]
        rotors += [
            f'    <body name="rotor_{j + 1}">',
            f'      <joint name="theta_{j + 1}" type="hinge" axis="0 0 1" '
            f'damping="{_f(tr.motor_damping[j])}"/>',
            f'      <inertial pos="0 0 0" mass="1" diaginertia="{_f([J, J, J])}"/>',
            "    </body>",
        ]
        tendons += [
            f'    <fixed name="cable_{j + 1}" stiffness="{_f(tr.cable_stiffness[j])}" '
            f'damping="{_f(tr.cable_damping[j])}" springlength="0 0">',
            f'      <joint joint="theta_{j + 1}" coef="1"/>',
            f'      <joint joint="q_{j + 1}" coef="-1"/>',
            "    </fixed>",
        ]
    g = model.gravity.linear
    return "\n".join([
        f'<mujoco model="{arm.name}">',
        '  <compiler angle="radian" inertiafromgeom="false" boundmass="0" boundinertia="0" '
        'balanceinertia="false" autolimits="true"/>',
        f'  <option timestep="{_f(timestep)}" integrator="{integrator}" gravity="{_f(g)}">',
        '    <flag contact="disable" constraint="disable"/>',
        "  </option>",
        "  <worldbody>",
        *links,
        *rotors,
        "  </worldbody>",
        "  <tendon>",
        *tendons,
        "  </tendon>",
        "</mujoco>",
    ]) + "\n"


@dataclass
class MujocoPlant:
    """A compiled MuJoCo model of an arm and where its states live.

    Attributes:
        model: ``mujoco.MjModel``.
        data: ``mujoco.MjData``.
        q_adr, v_adr: qpos / qvel (= dof) indices of the link joints, in Pinocchio's order.
        th_adr, w_adr: qpos / qvel indices of the rotor joints.
        friction: The ``mjcb_passive`` callback (a numba cfunc) kept alive, or None.
    """

    model: Any
    data: Any
    q_adr: np.ndarray
    v_adr: np.ndarray
    th_adr: np.ndarray
    w_adr: np.ndarray
    friction: Any = None

    def install(self) -> None:
        """Make this plant's friction callback MuJoCo's (global) ``mjcb_passive``, or clear it."""
        set_passive_callback(None if self.friction is None else self.friction.address)

    def set_state(self, x: np.ndarray, tau_m: np.ndarray, tau_d: np.ndarray) -> None:
        """Write x = [q, θ, q̇, θ̇] and the inputs (τ_m on the rotors, −τ_d on the links)."""
        n = self.q_adr.size
        d = self.data
        d.qpos[self.q_adr], d.qpos[self.th_adr] = x[:n], x[n:2 * n]
        d.qvel[self.v_adr], d.qvel[self.w_adr] = x[2 * n:3 * n], x[3 * n:]
        d.qfrc_applied[:] = 0.0
        d.qfrc_applied[self.v_adr] = -np.asarray(tau_d, dtype=float)
        d.qfrc_applied[self.w_adr] = np.asarray(tau_m, dtype=float)

    def state(self) -> np.ndarray:
        """x = [q, θ, q̇, θ̇] read back."""
        d = self.data
        return np.concatenate([d.qpos[self.q_adr], d.qpos[self.th_adr], d.qvel[self.v_adr],
                               d.qvel[self.w_adr]])

    def derivative(self, x: np.ndarray, tau_m: np.ndarray, tau_d: np.ndarray) -> np.ndarray:
        """ẋ = [q̇, θ̇, q̈, θ̈] from ``mj_forward`` (compare ``FlexiblePlant.derivative``)."""
        import mujoco

        self.set_state(x, tau_m, tau_d)
        mujoco.mj_forward(self.model, self.data)
        n = self.q_adr.size
        a = self.data.qacc
        return np.concatenate([x[2 * n:3 * n], x[3 * n:], a[self.v_adr], a[self.w_adr]])


def _friction_callback(plant: MujocoPlant, fc: np.ndarray, vs: np.ndarray) -> Any:
    """A compiled ``mjcb_passive``: qfrc_passive[link] −= F_c tanh(q̇ / v_s). The addresses of
    this MjData's qvel and qfrc_passive are compiled in (MuJoCo's RK4 stages overwrite those
    buffers in place), so the callback serves this one MjData."""
    import numba as nb
    from numba import types

    from cdm_arm.plant.kernels.pointers import _view

    nv = plant.model.nv
    a_v = plant.data.qvel.ctypes.data
    a_f = plant.data.qfrc_passive.ctypes.data
    dof = plant.v_adr.astype(np.int64).copy()
    fc = np.ascontiguousarray(fc, dtype=float)
    vs = np.ascontiguousarray(vs, dtype=float)

    @nb.cfunc(types.void(types.voidptr, types.voidptr))
    def passive(m, d):  # noqa: ARG001 - mjfGeneric(const mjModel*, mjData*)
        v = _view(a_v, nv)
        f = _view(a_f, nv)
        for j in range(dof.size):
            i = dof[j]
            f[i] -= fc[j] * np.tanh(v[i] / vs[j])

    return passive


def libmujoco() -> ctypes.CDLL:
    """The MuJoCo library the Python bindings loaded (same file, so the same globals)."""
    import mujoco

    folder = Path(mujoco.__file__).parent
    libs = sorted(folder.glob("libmujoco.so*")) + sorted(folder.glob("libmujoco*.dylib"))
    if not libs:
        raise FileNotFoundError(f"no libmujoco in {folder}")
    return ctypes.CDLL(str(libs[0]))


def set_passive_callback(address: int | None) -> None:
    """Set MuJoCo's global ``mjcb_passive`` to a C function address (None: clear it)."""
    ctypes.c_void_p.in_dll(libmujoco(), "mjcb_passive").value = address


def load_mujoco(arm: Arm, timestep: float = 1e-3, integrator: str = "RK4") -> MujocoPlant:
    """Compile :func:`build_mjcf` and install the friction callback where F_c ≠ 0 (MuJoCo's
    callbacks are global: the last plant loaded owns it)."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(build_mjcf(arm, timestep, integrator))
    data = mujoco.MjData(model)
    n = arm.n_joints

    def adr(prefix: str, field: str) -> np.ndarray:
        return np.array([int(getattr(model.joint(f"{prefix}_{j + 1}"), field)[0])
                         for j in range(n)], dtype=np.int64)

    plant = MujocoPlant(model, data, adr("q", "qposadr"), adr("q", "dofadr"),
                        adr("theta", "qposadr"), adr("theta", "dofadr"))
    tr = arm.transmission
    if np.any(np.asarray(tr.coulomb_friction) != 0.0):
        plant.friction = _friction_callback(plant, tr.coulomb_friction, tr.coulomb_velocity)
    plant.install()
    return plant


def check_accelerations(arm: Arm, samples: int = 20, seed: int = 0) -> float:
    """Largest relative difference between MuJoCo's accelerations and
    ``FlexiblePlant.derivative`` over random states and inputs: max |a_mj − a| / max |a|
    per sample (q uniform in ±π, θ − q up to 1e-3 rad, velocities up to 2 rad/s,
    torques up to 10 N·m)."""
    plant = FlexiblePlant(arm)
    mj = load_mujoco(arm)
    rng = np.random.default_rng(seed)
    n = arm.n_joints
    worst = 0.0
    for _ in range(samples):
        q = rng.uniform(-np.pi, np.pi, n)
        x = np.concatenate([q, q + rng.uniform(-1e-3, 1e-3, n), rng.uniform(-2, 2, n),
                            rng.uniform(-2, 2, n)])
        tau_m = rng.uniform(-10, 10, n)
        tau_d = rng.uniform(-1, 1, n)
        a = plant.derivative(x, tau_m, tau_d)[2 * n:]
        b = mj.derivative(x, tau_m, tau_d)[2 * n:]
        worst = max(worst, float(np.max(np.abs(b - a)) / np.max(np.abs(a))))
    set_passive_callback(None)
    return worst
