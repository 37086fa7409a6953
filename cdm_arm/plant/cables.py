"""The plant on a routed cable transmission, with cables that go slack (issue 26).

State x = [q (n), θ (m), q̇ (n), θ̇ (m)], inputs u (motor torques, m) and τ_d (n)::

    δ = B θ − R q,  s = k ∘ δ + d ∘ δ̇ + t_0,  t = s (closed) | max(0, s) (open)
    M(q) q̈ + C q̇ + g + f_r(q̇) + τ_d = Rᵀ t          (links: Pinocchio ABA)
    J θ̈ + d_m θ̇ = u − Bᵀ t                          (motors)

(:mod:`cdm_arm.model.routing` for R, B and the signs.) With an identity, closed routing this
is SPEC section 1 term for term, and :meth:`CablePlant.derivative` and :meth:`jacobian` agree
with :class:`~cdm_arm.plant.flexible.FlexiblePlant`'s to round-off (``tests/test_cables.py``);
the scenario code runs today's plant itself on such a routing.

The kink. An open cable's tension is not differentiable at s = 0, so a step across it loses
the method's order and its error estimate. :meth:`CablePlant.step_info` keeps every sub-step on
one smooth piece: each sub-step fixes the *mode* (which open cables are taut) at its start and
uses that mode's exact Jacobian; when a trial sub-step that passed the error test ends with an
open cable's s on the other side of zero (beyond :data:`KINK_TOL`), the sub-step is retried,
shortened to the crossing located by regula falsi (Illinois) on s_j(h), until it ends with
|s_j| <= ``KINK_TOL``; the next sub-step starts on the kink and takes the mode s is heading to
(the sign of ṡ). A crossing and return inside one sub-step (s changes sign twice) is not seen
at the step's end; the error estimate is then what guards it.

The tight reference is :func:`integrate_cables_reference`: SciPy ``solve_ivp`` (DOP853)
with a terminal event on every open cable's s, restarted at each kink. The compiled engine's
plant (:mod:`cdm_arm.plant.kernels.cables`) is :meth:`CablePlant.step_info` line for line;
this class stays its readable definition.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.integrate import solve_ivp

from ..errors import DIVERGENCE_LIMIT, ModelError, SimulationDiverged, StepSizeTooSmall
from ..model.arm import Arm
from ..model.routing import CableRouting
from .step_control import StepControl, StepInfo
from .tableaus import TABLEAUS

__all__ = ["CablePlant", "CableState", "KINK_TOL", "integrate_cables_reference"]

#: |s| [N] below which a sub-step counts as ending on an open cable's kink.
KINK_TOL = 1e-7
#: Most regula-falsi trials to locate one kink before the sub-step is simply halved.
KINK_ITERATIONS = 40


@dataclass(frozen=True, eq=False)
class CableState:
    """State at time ``t`` [s]: x = [q, θ, q̇, θ̇], n joints and m motors (read-only)."""

    t: float
    x: np.ndarray
    n: int
    m: int

    def __post_init__(self) -> None:
        x = np.array(self.x, dtype=float)
        if x.shape != (2 * (self.n + self.m),):
            raise ModelError(f"state should have 2(n + m) = {2 * (self.n + self.m)} entries "
                             f"[q, theta, dq, dtheta], its shape is {x.shape}", field="x",
                             value=x.shape)
        x.setflags(write=False)
        object.__setattr__(self, "x", x)

    @property
    def q(self) -> np.ndarray:
        return self.x[: self.n]

    @property
    def theta(self) -> np.ndarray:
        return self.x[self.n : self.n + self.m]

    @property
    def dq(self) -> np.ndarray:
        return self.x[self.n + self.m : 2 * self.n + self.m]

    @property
    def dtheta(self) -> np.ndarray:
        return self.x[2 * self.n + self.m :]


class CablePlant:
    """The routed, slack-capable plant, integrated by an error-controlled Rosenbrock method
    that locates every kink (module docstring).

    Args:
        arm: The arm (its links and its own transmission's friction are not used: the
            routing's friction serves).
        routing: The cable routing (its joints those of the arm).
        method: A name of :data:`~cdm_arm.plant.tableaus.TABLEAUS` (default ``"rodas4"``,
            a Rosenbrock method: it is given the exact Jacobian every sub-step).
        control: The error control (tolerances, step-size rule).
    """

    def __init__(self, arm: Arm, routing: CableRouting, method: str = "rodas4",
                 control: StepControl | None = None) -> None:
        if routing.joint_names != arm.joint_names:
            raise ModelError(f"routing joints {list(routing.joint_names)} do not match the "
                             f"arm's {list(arm.joint_names)}", source=routing.source,
                             field="joints")
        if method not in TABLEAUS:
            raise ModelError(f"unknown method {method!r}; known: {sorted(TABLEAUS)}",
                             field="method", value=method)
        self.arm, self.routing = arm, routing
        self.tableau = TABLEAUS[method]
        self.control = control or StepControl()
        self.n, self.m, self.c = routing.n_joints, routing.n_motors, routing.n_cables
        self._model, self._data = arm.model, arm.model.createData()
        r = routing
        self._R, self._B = np.array(r.routing), np.array(r.motor_map)
        self._k, self._d, self._t0 = r.stiffness, r.damping, r.tension_offset
        self._open = np.array(r.open)
        self._J, self._dm = r.motor_inertia, r.motor_damping
        self._Fv, self._Fc, self._vs = r.viscous_friction, r.coulomb_friction, r.coulomb_velocity
        # The first sub-step the last period proposed, and where that period ended: it
        # serves only a step that starts there (else a step is a function of its inputs).
        self._carry, self._ended = 0.0, (math.nan, np.empty(0))

    # ------------------------------------------------------------------ model pieces
    def split(self, x: np.ndarray) -> tuple[np.ndarray, ...]:
        """(q, θ, q̇, θ̇) of a state vector."""
        n, m = self.n, self.m
        return x[:n], x[n : n + m], x[n + m : 2 * n + m], x[2 * n + m :]

    def tension_argument(self, x: np.ndarray) -> np.ndarray:
        """s = k ∘ δ + d ∘ δ̇ + t_0 [N] per cable (the tension of a taut cable)."""
        q, th, v, w = self.split(x)
        return (self._k * (self._B @ th - self._R @ q) + self._d * (self._B @ w - self._R @ v)
                + self._t0)

    def tensions(self, x: np.ndarray) -> np.ndarray:
        """Cable tensions t [N]: s, clipped at 0 on open cables."""
        s = self.tension_argument(x)
        return np.where(self._open, np.maximum(s, 0.0), s)

    def slack(self, x: np.ndarray) -> np.ndarray:
        """Per cable, True where an open cable carries no tension (s <= 0)."""
        return self._open & (self.tension_argument(x) <= 0.0)

    def friction(self, v: np.ndarray) -> np.ndarray:
        """Link friction f_r(q̇) [N·m]."""
        return self._Fv * v + self._Fc * np.tanh(v / self._vs)

    def derivative(self, x: np.ndarray, u: np.ndarray, tau_d: np.ndarray) -> np.ndarray:
        """ẋ = f(x) with the motor torques u [N·m] and τ_d [N·m] held."""
        q, th, v, w = self.split(x)
        t = self.tensions(x)
        ddq = pin.aba(self._model, self._data, q, v, self._R.T @ t - self.friction(v) - tau_d,
                      pin.Convention.WORLD)
        ddth = (u - self._B.T @ t - self._dm * w) / self._J
        return np.concatenate([v, w, ddq, ddth])

    def jacobian(self, x: np.ndarray, u: np.ndarray, tau_d: np.ndarray,
                 taut: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(∂f/∂x, f(x)) with the open cables of ``taut`` (default: s > 0) differentiated as
        taut and the others as slack: the exact Jacobian of the mode's smooth piece."""
        n, m = self.n, self.m
        q, th, v, w = self.split(x)
        s = self.tension_argument(x)
        t = np.where(self._open, np.maximum(s, 0.0), s)
        if taut is None:
            taut = s > 0.0
        a = np.where(self._open, taut, True).astype(float)
        tanh = np.tanh(v / self._vs)
        tau = self._R.T @ t - (self._Fv * v + self._Fc * tanh) - tau_d
        ddq_dq, ddq_dv, minv = pin.computeABADerivatives(self._model, self._data, q, v, tau)
        ddq = np.array(self._data.ddq)
        minv = np.array(minv)
        ak, ad = (a * self._k)[:, None], (a * self._d)[:, None]
        dt_dq, dt_dth = -ak * self._R, ak * self._B
        dt_dv, dt_dw = -ad * self._R, ad * self._B
        Rt = self._R.T
        fr_slope = self._Fv + self._Fc * (1.0 - tanh * tanh) / self._vs
        N = 2 * (n + m)
        jac = np.zeros((N, N))
        iq, ith, iv, iw = (slice(0, n), slice(n, n + m), slice(n + m, 2 * n + m),
                           slice(2 * n + m, N))
        jac[iq, iv] = np.eye(n)
        jac[ith, iw] = np.eye(m)
        jac[iv, iq] = np.array(ddq_dq) + minv @ (Rt @ dt_dq)
        jac[iv, ith] = minv @ (Rt @ dt_dth)
        jac[iv, iv] = np.array(ddq_dv) + minv @ (Rt @ dt_dv - np.diag(fr_slope))
        jac[iv, iw] = minv @ (Rt @ dt_dw)
        Bt_J = self._B.T / self._J[:, None]
        jac[iw, iq] = -Bt_J @ dt_dq
        jac[iw, ith] = -Bt_J @ dt_dth
        jac[iw, iv] = -Bt_J @ dt_dv
        jac[iw, iw] = -Bt_J @ dt_dw - np.diag(self._dm / self._J)
        ddth = (u - self._B.T @ t - self._dm * w) / self._J
        return jac, np.concatenate([v, w, ddq, ddth])

    def energy(self, x: np.ndarray) -> float:
        """Total mechanical energy [J]: links (kinetic + gravity), motors (kinetic), cables
        (½ k δ² on taut closed cables; on open ones ½ k δ² while k δ + t_0 > 0, i.e. the
        elastic energy of a cable without damping's share: exact for d = 0 or taut cables)."""
        q, th, v, w = self.split(x)
        delta = self._B @ th - self._R @ q
        stretched = ~self._open | (self._k * delta + self._t0 > 0.0)
        spring = np.where(stretched, 0.5 * self._k * delta**2 + self._t0 * delta, 0.0)
        return (self.arm.kinetic_energy(q, v) + self.arm.potential_energy(q)
                + 0.5 * float(np.sum(self._J * w**2)) + float(np.sum(spring)))

    def power_in(self, x: np.ndarray, u: np.ndarray, tau_d: np.ndarray) -> float:
        """Power of the motor torques and the disturbance [W]."""
        _q, _th, v, w = self.split(x)
        return float(u @ w - tau_d @ v)

    def dissipation(self, x: np.ndarray) -> float:
        """Power dissipated [W] (>= 0): cable damping (taut cables), motor damping, friction."""
        q, th, v, w = self.split(x)
        ddelta = self._B @ w - self._R @ v
        taut = ~self._open | (self.tension_argument(x) > 0.0)
        return float(np.sum(np.where(taut, self._d * ddelta**2, 0.0))
                     + np.sum(self._dm * w**2) + v @ self.friction(v))

    # ------------------------------------------------------------------ states
    def state(self, t: float, x: np.ndarray) -> CableState:
        return CableState(t, x, self.n, self.m)

    def equilibrium_state(self, q0: np.ndarray, tensions: np.ndarray,
                          t: float = 0.0) -> CableState:
        """At rest at ``q0`` with the cables carrying ``tensions`` [N] (which should balance
        gravity, Rᵀ t = g(q0): the tension distribution's answer for g(q0)). Each motor's
        angle is the least-squares one with B θ − R q0 = (t − t_0)/k; the motors are held by
        u = Bᵀ t."""
        q0 = self.arm.check_q(q0, "q0")
        delta = (np.asarray(tensions, float) - self._t0) / self._k
        theta = np.linalg.lstsq(self._B, delta + self._R @ q0, rcond=None)[0]
        zn, zm = np.zeros(self.n), np.zeros(self.m)
        return CableState(t, np.concatenate([q0, theta, zn, zm]), self.n, self.m)

    # ------------------------------------------------------------------ integration
    def _trial(self, x: np.ndarray, jac: np.ndarray, f0: np.ndarray, u: np.ndarray,
               tau_d: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        """One Rosenbrock sub-step of size h from x: (x⁺, error estimate)."""
        tab = self.tableau
        lu = _lu(np.eye(x.size) / (h * tab.gamma) - jac)
        return tab.step(x, f0, h, lambda xi: self.derivative(xi, u, tau_d),
                        lambda rhs: _solve(lu, rhs))

    def _mode(self, s: np.ndarray, f0: np.ndarray) -> np.ndarray:
        """Which open cables count as taut for the sub-step starting at s: s > KINK_TOL, or
        on the kink (|s| <= KINK_TOL) heading up (ṡ > 0, from the taut law's derivative)."""
        v, w, ddq, ddth = self.split(f0)
        ds = (self._k * (self._B @ w - self._R @ v)
              + self._d * (self._B @ ddth - self._R @ ddq))
        return np.where(np.abs(s) <= KINK_TOL, ds > 0.0, s > 0.0)

    def step_info(self, state: CableState, u: np.ndarray, dt: float,
                  tau_d: np.ndarray | None = None) -> tuple[CableState, StepInfo]:
        """Advance by ``dt`` [s] with u and τ_d held (zero-order hold), error-controlled
        sub-steps that end on every kink they meet. Returns the new state and the sub-steps
        (rejections include the kink-locating retries).

        Raises:
            SimulationDiverged: a non-finite or huge state.
            StepSizeTooSmall: a sub-step below ``control.min_step`` needed.
        """
        u, tau_d = self._check_inputs(state, u, dt, tau_d)
        exponent = -1.0 / (self.tableau.embedded_order + 1)
        x = np.array(state.x)
        t_end, x_end = self._ended
        continues = state.t == t_end and np.array_equal(state.x, x_end)
        h = self._carry if continues and 0.0 < self._carry <= dt else float(dt)
        done, h_min, accepted, rejected = 0.0, math.inf, 0, 0
        first = True
        while done < dt * (1.0 - 1e-12):
            h = min(h, dt - done)
            s0 = self.tension_argument(x)
            f_true = self.derivative(x, u, tau_d)
            taut = self._mode(s0, f_true)
            jac, f0 = self.jacobian(x, u, tau_d, taut)
            x_new, h, rej, factor = self._accepted_trial(x, jac, f0, u, tau_d, h, s0, taut,
                                                         exponent, state.t + done)
            rejected += rej
            if first:
                self._carry = h * factor
                first = False
            accepted += 1
            h_min = min(h_min, h)
            done += h
            x = x_new
            self._check(x, state.t + done)
            h *= factor
        out = CableState(state.t + dt, x, self.n, self.m)
        self._ended = (out.t, out.x)
        return out, StepInfo(accepted, rejected, h_min)

    def _check_inputs(self, state: CableState, u: object, dt: float,
                      tau_d: object) -> tuple[np.ndarray, np.ndarray]:
        """(u, τ_d) as finite float arrays of shapes (m,) and (n,); a state of this plant and
        a finite dt > 0, else :class:`ModelError` naming the input."""
        if not isinstance(state, CableState) or (state.n, state.m) != (self.n, self.m):
            raise ModelError(f"state should be a CableState of {self.n} joints and {self.m} "
                             f"motors, got {state!r:.80}", field="state")
        if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
            raise ModelError(f"dt must be a finite number > 0 [s], got {dt!r}", field="dt",
                             value=dt)
        out = []
        for name, v, size in (("u", u, self.m), ("tau_d", tau_d, self.n)):
            arr = np.zeros(size) if v is None else np.asarray(v, dtype=float)
            if arr.shape != (size,) or not np.all(np.isfinite(arr)):
                raise ModelError(f"{name} should be {size} finite numbers, got shape "
                                 f"{arr.shape}", field=name, value=arr.tolist())
            out.append(arr)
        return out[0], out[1]

    def _error_norm(self, x: np.ndarray, x_new: np.ndarray, err: np.ndarray) -> float:
        ctl = self.control
        scale = ctl.atol + ctl.rtol * np.maximum(np.abs(x), np.abs(x_new))
        return float(np.sqrt(np.mean((err / scale) ** 2)))

    def _crossing(self, s: np.ndarray, taut: np.ndarray) -> np.ndarray:
        """Per cable, whether s lies beyond the kink on the side the mode ``taut`` excludes."""
        return self._open & np.where(taut, s < -KINK_TOL, s > KINK_TOL)

    def _accepted_trial(self, x: np.ndarray, jac: np.ndarray, f0: np.ndarray, u: np.ndarray,
                        tau_d: np.ndarray, h: float, s0: np.ndarray, taut: np.ndarray,
                        exponent: float, t: float) -> tuple[np.ndarray, float, int, float]:
        """(x⁺, the h taken, rejected trials, the factor giving the next h): trials shrink on
        the error test; one that passes but crosses a kink starts the kink location."""
        ctl = self.control
        rejected = 0
        while True:
            x_new, err = self._trial(x, jac, f0, u, tau_d, h)
            norm = self._error_norm(x, x_new, err)
            factor = (ctl.max_shrink if not math.isfinite(norm) else ctl.max_growth
                      if norm == 0.0 else min(ctl.max_growth,
                                              max(ctl.max_shrink, ctl.safety * norm**exponent)))
            if math.isfinite(norm) and norm <= 1.0:
                s1 = self.tension_argument(x_new)
                if not self._crossing(s1, taut).any():
                    return x_new, h, rejected, (min(factor, 1.0) if rejected else factor)
                x_k, h_k, tries = self._locate(x, jac, f0, u, tau_d, h, s0, s1, taut)
                return x_k, h_k, rejected + tries, h * min(factor, 1.0) / h_k
            rejected += 1
            h *= min(factor, 1.0)
            if h < ctl.min_step:
                ratio = np.abs(err) / (ctl.atol + ctl.rtol * np.abs(x))
                i = int(np.argmax(np.where(np.isfinite(ratio), ratio, np.inf)))
                var, who = self._names()[i]
                raise StepSizeTooSmall(var, who, t, h, ctl.min_step)

    def _locate(self, x: np.ndarray, jac: np.ndarray, f0: np.ndarray, u: np.ndarray,
                tau_d: np.ndarray, h: float, s0: np.ndarray, s1: np.ndarray,
                taut: np.ndarray) -> tuple[np.ndarray, float, int]:
        """The sub-step from x that ends on the first kink inside (0, h]: regula falsi
        (Illinois) on s_j(τ) of the earliest-crossing cable j, each trial a sub-step of size
        τ with the same Jacobian. (x⁺, τ, trials); after :data:`KINK_ITERATIONS` trials the
        last one that crossed nothing serves (the next sub-step meets the kink at once)."""
        lo, hi = 0.0, h
        x_lo, s_lo_vec = x, s0
        wrong = self._crossing(s1, taut)
        frac = np.where(wrong, s0 / np.where(wrong, s0 - s1, 1.0), np.inf)
        j = int(np.argmin(frac))
        g_lo, g_hi = float(s0[j]), float(s1[j])
        side = 0
        for tries in range(1, KINK_ITERATIONS + 1):
            tau = (lo * g_hi - hi * g_lo) / (g_hi - g_lo)
            if not lo < tau < hi:
                tau = 0.5 * (lo + hi)
            x_t, err = self._trial(x, jac, f0, u, tau_d, tau)
            s_t = self.tension_argument(x_t)
            others = self._crossing(s_t, taut)
            others[j] = False
            if others.any():  # another cable crosses first: locate that one in [lo, tau]
                frac = np.where(others, s_lo_vec / np.where(others, s_lo_vec - s_t, 1.0),
                                np.inf)
                j = int(np.argmin(frac))
                hi = tau
                g_lo, g_hi, side = float(s_lo_vec[j]), float(s_t[j]), 0
                continue
            g = float(s_t[j])
            if abs(g) <= KINK_TOL and self._error_norm(x, x_t, err) <= 1.0:
                return x_t, tau, tries
            if (g > 0.0) == bool(taut[j]):  # not there yet
                lo, g_lo, x_lo, s_lo_vec = tau, g, x_t, s_t
                if side == -1:
                    g_hi *= 0.5
                side = -1
            else:
                hi, g_hi = tau, g
                if side == 1:
                    g_lo *= 0.5
                side = 1
        if lo > 0.0:
            return x_lo, lo, KINK_ITERATIONS
        x_t, _err = self._trial(x, jac, f0, u, tau_d, hi)
        return x_t, hi, KINK_ITERATIONS

    def _check(self, x: np.ndarray, t: float) -> None:
        bad = ~np.isfinite(x) | (np.abs(x) > DIVERGENCE_LIMIT)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            var, who = self._names()[i]
            raise SimulationDiverged(var, who, t, float(x[i]))

    def _names(self) -> list[tuple[str, str]]:
        """(variable, joint or motor) of each state entry."""
        joints, motors = self.arm.joint_names, self.routing.motor_names
        return ([("q", j) for j in joints] + [("theta", m) for m in motors]
                + [("dq", j) for j in joints] + [("dtheta", m) for m in motors])

    def step(self, state: CableState, u: np.ndarray, dt: float,
             tau_d: np.ndarray | None = None) -> CableState:
        """:meth:`step_info` without the sub-step report."""
        return self.step_info(state, u, dt, tau_d)[0]

    def describe(self) -> dict[str, object]:
        """The integrator settings, for a run's metadata."""
        return {"method": self.tableau.name, "mode": "error-controlled, kink-locating",
                "rtol": self.control.rtol, "atol": self.control.atol, "kink_tol_N": KINK_TOL}


def _lu(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from scipy.linalg import lu_factor

    return lu_factor(a)


def _solve(lu: tuple[np.ndarray, np.ndarray], b: np.ndarray) -> np.ndarray:
    from scipy.linalg import lu_solve

    return lu_solve(lu, b)


def integrate_cables_reference(plant: CablePlant, x0: np.ndarray, u: np.ndarray, dt: float,
                               tau_d: np.ndarray | None = None, rtol: float = 1e-12,
                               atol: float = 1e-12) -> tuple[np.ndarray, int]:
    """The tight reference: states at every sample, shape ``(K + 1, 2(n + m))``, for ZOH
    motor torques ``u`` (K, m) and ``tau_d`` (K, n), with DOP853 restarted at every sample
    and at every kink (a terminal ``solve_ivp`` event on each open cable's s). Returns the
    states and the number of kinks met."""
    tau_d = np.zeros((len(u), plant.n)) if tau_d is None else np.asarray(tau_d, float)
    out = np.empty((len(u) + 1, len(x0)))
    out[0] = x = np.array(x0, dtype=float)
    opened = np.flatnonzero(plant.routing.open)
    events = []
    for j in opened:
        def ev(_t: float, y: np.ndarray, *_a: object, j: int = int(j)) -> float:
            return float(plant.tension_argument(y)[j])
        ev.terminal = True  # type: ignore[attr-defined]
        events.append(ev)
    kinks = 0
    for k in range(len(u)):
        t = 0.0
        while t < dt:
            sol = solve_ivp(lambda _t, y, uu, dd: plant.derivative(y, uu, dd), (t, dt), x,
                            method="DOP853", rtol=rtol, atol=atol, args=(u[k], tau_d[k]),
                            events=events or None)
            if sol.status == -1:
                raise RuntimeError(f"reference integration failed at sample {k}: {sol.message}")
            x = sol.y[:, -1]
            if sol.status == 1:  # a kink: restart just past it
                kinks += 1
                t = float(sol.t[-1])
                if dt - t < 1e-15:
                    break
                # step over the root so that the event does not fire again at once
                f = plant.derivative(x, u[k], tau_d[k])
                h = min(1e-12, dt - t)
                x = x + h * f
                t += h
            else:
                t = dt
        out[k + 1] = x
    return out, kinks
