"""What the tuner knows of an arm and a run (:class:`RunModel`: transmissions, the inertias the
reference visits, the envelope's amplitude, the control period, the TDE form), its windows and
coupled checks, and :func:`k1_ceiling`, the critical k1 of the adaptive laws.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...signals.run_poses import MOVE_SAMPLES, envelope_horizon, move_poses
from .loop_model import (
    _STABLE,
    IMPLICIT_CASE,
    JointModel,
    OuterLoop,
    _delay,
    _joint_filter,
    _joint_loop,
    _joint_subset,
    closed_loop_matrix,
    discretise,
    outer_loops,
    spectral_radius,
)
from .windows import GAIN_MARGIN, JointWindow, joint_windows

__all__ = ["RunModel", "k1_ceiling", "UNCONSTRAINED_AMPLITUDE"]

#: S amplitude [rad] of the describing-function gains for a joint without an envelope.
UNCONSTRAINED_AMPLITUDE = 1e-3


@dataclass(frozen=True)
class RunModel:
    """What the tuning needs to know of an arm and a run.

    Attributes:
        joint_names: Joint names. J, k_s, d_s, d_m, f_v: Transmission arrays ``(n,)``.
        m_range: ``(n, 3)``: per joint the link inertias the reference visits [kg·m²]: the
            min over poses of 1 / (M⁻¹)_ii (the other links free), and the min and max of
            M_ii (the other links held); see :func:`joint_windows`.
        poses: The sampled poses ``(P, n)`` [rad]; M: their mass matrices ``(P, n, n)``.
        amplitude: S amplitude per joint [rad] of the describing-function gains: half the
            tightest envelope width of the run (:data:`UNCONSTRAINED_AMPLITUDE` if none).
        width: Tightest envelope width per joint, min over the run of min(Ω_L, Ω_H) [rad]
            (``inf`` for an unconstrained joint).
        dt: Control period [s].
    """

    joint_names: tuple[str, ...]
    J: np.ndarray
    k_s: np.ndarray
    d_s: np.ndarray
    d_m: np.ndarray
    f_v: np.ndarray
    m_range: np.ndarray
    poses: np.ndarray
    M: np.ndarray
    amplitude: np.ndarray
    width: np.ndarray
    dt: float
    _sampled: dict[int, tuple[JointModel, tuple]] = field(default_factory=dict, repr=False,
                                                         compare=False)

    @classmethod
    def of(cls, arm: Any, reference: Any, envelope: Any, duration: float, dt: float,
           poses: int = MOVE_SAMPLES, q0: np.ndarray | None = None) -> RunModel:
        """From an :class:`~cdm_arm.model.arm.Arm`, a reference q_d(t), an envelope (or ``None``),
        the run's duration [s] and control period [s]: ``poses`` poses of the move and the
        start pose ``q0`` (:func:`cdm_arm.signals.run_poses.move_poses`: the same whatever the
        duration); the envelope's tightest width up to :func:`~cdm_arm.signals.run_poses.
        envelope_horizon` (the duration, or the time the envelope settles)."""
        Q = move_poses(reference, q0, poses)
        Ms = np.array([arm.mass_matrix(q) for q in Q])
        diag = np.diagonal(Ms, axis1=1, axis2=2)
        free = 1.0 / np.diagonal(np.linalg.inv(Ms), axis1=1, axis2=2)
        m_range = np.stack([free.min(axis=0), diag.min(axis=0), diag.max(axis=0)], axis=1)
        n = arm.n_joints
        if envelope is None:
            width = np.full(n, np.inf)
        else:
            horizon = envelope_horizon(envelope, duration)
            tt = np.linspace(0.0, horizon, max(2, min(2001, round(horizon / dt) + 1)))
            env = envelope.sample(tt)  # (N, 2, n): low, high
            width = np.minimum(env[:, 0], env[:, 1]).min(axis=0)
        amplitude = np.where(np.isfinite(width), 0.5 * width, UNCONSTRAINED_AMPLITUDE)
        tr = arm.transmission
        return cls(tuple(arm.joint_names), np.array(tr.motor_inertia),
                   np.array(tr.cable_stiffness), np.array(tr.cable_damping),
                   np.array(tr.motor_damping), np.array(tr.viscous_friction), m_range, Q, Ms,
                   amplitude, width, float(dt))

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def loops(self, kind: str, gains: Mapping[str, Any],
              joints: Sequence[int] | None = None) -> list[OuterLoop]:
        """:func:`outer_loops` of ``kind`` for this run, with the robust law's deadbeat case
        ("implicit, S+ = 0") kept only on the joints where its implicit step can hold S = 0:
        those (of ``joints``, default all) whose deadbeat window of M̄ and the explicit cases'
        window overlap by at least :data:`GAIN_MARGIN`² (an M̄ with the margin to both). On the
        others that case is replaced by the "k1 = k1_init" one.

        Why (issue 20 regression): the deadbeat loop ϖ u = −ė − S/h does not depend on k1, k3,
        and on a stiff-inertia joint (UR5 elbow, J + M_ii = 1.69 kg·m² at h = 1 ms) its window
        lies below the explicit law's (0.0008 .. 0.011 against 0.017 .. 0.14). Required on every
        joint it made every candidate fail, the gains fell to the ladder's bottom and M̄ to an
        unstable compromise. It is only the law's small-signal loop inside the set-valued
        region ‖S + h z‖ <= ½ h² k2; where it cannot be stable with the explicit cases, S
        leaves that region and the implicit step runs on its super-twisting branch, which
        the explicit cases linearise (the law as it ran before the deadbeat case was added,
        commit 11b7349: UR5 and Panda kept the envelope)."""
        loops = outer_loops(kind, gains, self.n, self.amplitude, self.dt)
        if not loops or loops[0].label != IMPLICIT_CASE:
            return loops
        idx = list(range(self.n)) if joints is None else list(joints)

        def win(cases: Sequence[OuterLoop]) -> list[JointWindow]:
            return joint_windows([self.joint_names[i] for i in idx], self.J[idx],
                                 self.m_range[idx], self.k_s[idx], self.d_s[idx],
                                 self.d_m[idx], self.f_v[idx],
                                 [_joint_subset(c, idx) for c in cases], self.dt,
                                 _delay(gains), gains.get("tde_filter_hz"),
                                 bool(gains.get("tde_averaged", False)))

        holds = np.zeros(self.n, dtype=bool)
        for i, a, b in zip(idx, win(loops[:1]), win(loops[1:]), strict=True):
            if a.window is not None and b.window is not None:
                lo, hi = max(a.window[0], b.window[0]), min(a.window[1], b.window[1])
                holds[i] = hi >= GAIN_MARGIN ** 2 * lo
        if holds.all():
            return loops
        dead, start = loops[0], loops[-1]

        def mix(x: Any, y: Any) -> np.ndarray:
            return np.where(holds, np.broadcast_to(np.asarray(x, dtype=float), (self.n,)),
                            np.broadcast_to(np.asarray(y, dtype=float), (self.n,)))

        return [OuterLoop(mix(dead.kp, start.kp), mix(dead.kd, start.kd),
                          mix(dead.ki_e, start.ki_e), mix(dead.ki_d, start.ki_d),
                          dead.label), *loops[1:]]

    def windows(self, kind: str, gains: Mapping[str, Any],
                joints: Sequence[int] | None = None) -> list[JointWindow]:
        """Per joint (all, or those of ``joints``), the stable window of M̄ of the one-joint
        model for the law ``kind`` with every gain given, over the inertias the reference
        visits (:func:`joint_windows`)."""
        idx = list(range(self.n)) if joints is None else list(joints)
        loops = self.loops(kind, gains, idx)
        return joint_windows([self.joint_names[i] for i in idx], self.J[idx],
                             self.m_range[idx], self.k_s[idx], self.d_s[idx],
                             self.d_m[idx],
                             self.f_v[idx], [_joint_subset(loop, idx) for loop in loops],
                             self.dt, _delay(gains),
                             _joint_filter(gains.get("tde_filter_hz"), idx),
                             bool(gains.get("tde_averaged", False)))

    def _pose(self, k: int) -> tuple[JointModel, tuple]:
        """The coupled linear model at sampled pose ``k`` and its sampling (cached)."""
        if k not in self._sampled:
            model = JointModel(self.J, self.M[k], self.k_s, self.d_s, self.d_m, self.f_v)
            self._sampled[k] = (model, discretise(model, self.dt))
        return self._sampled[k]

    def coupled_radius(self, kind: str, gains: Mapping[str, Any],
                       poses: Sequence[int] | None = None) -> float:
        """Largest spectral radius of the coupled linear loop (the full M(q) of each sampled
        pose, every joint with its M̄ and law) over the poses (all, or the indices ``poses``)
        and the adaptive-gain cases."""
        loops = self.loops(kind, gains)
        worst = 0.0
        for k in range(len(self.M)) if poses is None else poses:
            model, sampled = self._pose(k)
            for loop in loops:
                A, _, _ = closed_loop_matrix(model, gains["M_bar"], loop, self.dt,
                                             _delay(gains), gains.get("tde_filter_hz"), sampled,
                                             bool(gains.get("tde_averaged", False)))
                worst = max(worst, spectral_radius(A))
        return worst

    def error_gain(self, kind: str, gains: Mapping[str, Any], omega: np.ndarray) -> np.ndarray:
        """Per joint, |e / τ_d| [rad/(N·m)] of the one-joint linear loop to a disturbance at
        ``omega`` [rad/s]: the law as it starts (AST-MFTSM at k1(0), AST-NFTSM at ρ1min, TDC
        as given; the stability cases' floor of k1 is not where the law runs), the worst of
        the held inertias M_ii the reference visits."""
        loops = self.loops(kind, gains)
        nominal = loops[-1] if kind in ("astmftsm", "astmftsm_robust") else loops[0]
        Mb = np.broadcast_to(np.asarray(gains["M_bar"], dtype=float), (self.n,))
        out = np.zeros(self.n)
        for i in range(self.n):
            for loop in (nominal,):
                one = _joint_loop(loop, i)
                for m in self.m_range[i, 1:]:
                    model = JointModel.single(self.J[i], m, self.k_s[i], self.d_s[i],
                                              self.d_m[i], self.f_v[i])
                    A, E, C = closed_loop_matrix(model, Mb[i], one, self.dt, _delay(gains),
                                                 _joint_filter(gains.get("tde_filter_hz"), i),
                                                 None,
                                                 bool(gains.get("tde_averaged", False)))
                    if spectral_radius(A) >= _STABLE:
                        out[i] = np.inf
                        continue
                    z = np.exp(1j * float(omega[i]) * self.dt)
                    g = C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, E)
                    out[i] = max(out[i], float(np.abs(g[0, 0])))
        return out


def k1_ceiling(run: Any, gains: Mapping[str, Any] | None = None, k1_hi: float = 1e3,
               rtol: float = 1e-2) -> float:
    """The largest k1 at which the linearised explicit law (:func:`outer_loops` with k1 held)
    is stable on every joint and inertia of ``run`` (a :class:`RunModel`) at the given M̃ and
    TDE form; 0 if none is: the critical gain of the adaptive laws
    (:mod:`cdm_arm.control.astmftsm_robust`, issue 11).

    The explicit law also for the robust law's semi-implicit step: its proportional gain is
    lower (at most 1/Δt), but its integral is the explicit one, k2 = η_q k1, and that is
    what a large k1 destabilises. The semi-implicit describing-function model alone lets k1
    grow without bound (its gain saturates): measured on a soft-cable run of
    benchmarks/robustness_2dof_wide.toml (tag 44, stiffness x0.48, damping x0.42, noise 3e-5
    rad), a ceiling of 500 derived that way let k1 climb and lost the envelope at 11.4 s; the
    explicit one (18) kept it."""
    from ..astmftsm import AstMftsmGains

    g = {**AstMftsmGains().as_dict(), **dict(gains or {})}
    n = run.n
    Mb = np.broadcast_to(np.asarray(g["M_bar"], dtype=float), (n,))

    def stable(k1: float) -> bool:
        loop = outer_loops("astmftsm", {**g, "k1_init": k1, "mu": k1}, n, run.amplitude)[1]
        for i in range(n):
            for m in run.m_range[i]:
                model = JointModel.single(run.J[i], m, run.k_s[i], run.d_s[i], run.d_m[i],
                                          run.f_v[i])
                A, _, _ = closed_loop_matrix(model, Mb[i], _joint_loop(loop, i), run.dt,
                                             _delay(g), _joint_filter(g.get("tde_filter_hz"), i),
                                             averaged=bool(g.get("tde_averaged")))
                if spectral_radius(A) >= 1.0 - 1e-12:
                    return False
        return True

    lo, hi = 1e-3, k1_hi
    if not stable(lo):
        return 0.0
    if stable(hi):
        return hi
    while hi / lo > 1 + rtol:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo
