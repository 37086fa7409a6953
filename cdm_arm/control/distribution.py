"""Tension distribution: joint torques τ from any law to cable tensions and motor torques.

Every law computes joint torques τ (n). :class:`TensionDistribution` finds tensions t (c)
with Rᵀ t = τ and t_min <= t <= t_max, and the motor torques u = Bᵀ t that hold them
(:mod:`cdm_arm.model.routing` for R, B). The cables are split into *groups*: the connected
components of the graph in which two cables are linked when they cross a common joint, so a
2n antagonistic arm is n groups of 2 cables on 1 joint and an n+1 arm one group of n+1 cables.
Per group of c_g cables on n_g joints:

- c_g = n_g (closed cables, e.g. today's one cable per joint): t = R_g⁻ᵀ τ_g, the routing's
  inverse; the bounds are only checked.
- c_g = n_g + 1 (the n+1 and the 2n arrangements): t = t_p + λ h, t_p = pinv(R_gᵀ) τ_g the
  minimum-norm solution and h the null vector of R_gᵀ (positive on open cables). Each bound
  is an interval of λ; their intersection [λ_lo, λ_hi] is computed in closed form (no LP, no
  iteration) and λ is the one nearest the pretension target (λ* = hᵀ(t_pre − t_p)/hᵀh),
  clipped into the interval. When the interval is empty (λ_lo > λ_hi), τ is not feasible: λ
  is the midpoint of the crossed interval, (λ_lo + λ_hi)/2, which shares the violation
  between the most restrictive lower and upper bound, t is clipped into its bounds (the
  torque actually made, Rᵀ t, differs from τ) and the sample is flagged *saturated*.

Groups with more null-space dimensions (a coupled 2n routing) are refused when the
distribution is built (:class:`~cdm_arm.errors.ModelError`), with the group named.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from ..errors import ModelError
from ..model.routing import CableRouting

__all__ = ["TensionDistribution", "Distributed", "cable_groups", "distribute"]


def cable_groups(routing: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """(cables, joints) index arrays of each connected group of the routing matrix R (c × n):
    cables linked through the joints they cross."""
    c, n = routing.shape
    touches = routing != 0.0
    seen = np.zeros(c, bool)
    groups = []
    for start in range(c):
        if seen[start]:
            continue
        cables, joints = {start}, set(np.flatnonzero(touches[start]).tolist())
        grown = True
        while grown:
            more = set(np.flatnonzero(touches[:, sorted(joints)].any(axis=1)).tolist())
            grown = not more <= cables
            cables |= more
            joints |= set(np.flatnonzero(touches[sorted(cables)].any(axis=0)).tolist())
        seen[sorted(cables)] = True
        groups.append((np.array(sorted(cables)), np.array(sorted(joints))))
    return groups


@dataclass(frozen=True, eq=False)
class Distributed:
    """One distribution's answer.

    Attributes:
        tensions: t [N], shape (c,).
        motor_torque: u = Bᵀ t [N·m], shape (m,).
        joint_torque: Rᵀ t [N·m], shape (n,): τ, unless saturated.
        saturated: True when τ was not feasible within the tension bounds.
    """

    tensions: np.ndarray
    motor_torque: np.ndarray
    joint_torque: np.ndarray
    saturated: bool


class _Group:
    """One group's pre-computed pieces (see the module docstring)."""

    def __init__(self, routing: CableRouting, cables: np.ndarray, joints: np.ndarray) -> None:
        self.cables, self.joints = cables, joints
        Rg = routing.routing[np.ix_(cables, joints)]
        self.lo = routing.tension_min[cables]
        self.hi = routing.tension_max[cables]
        self.pre = routing.pretension[cables]
        cg, ng = Rg.shape
        names = [routing.cable_names[j] for j in cables]
        if cg == ng:
            self.inverse = np.linalg.inv(Rg.T)
            self.h = None
        elif cg == ng + 1:
            self.pinv = np.linalg.pinv(Rg.T)
            _u, _s, vt = np.linalg.svd(Rg.T)
            h = vt[-1]
            opened = routing.open[cables]
            if opened.any():
                h = h if h[opened][0] > 0 else -h
            self.h = h / np.max(np.abs(h))
            self.hh = float(self.h @ self.h)
        else:
            raise ModelError(
                f"cables {names} on joints "
                f"{[routing.joint_names[i] for i in joints]} form a group of {cg} cables on "
                f"{ng} joints: the tension distribution handles n (closed) and n+1 cables per "
                "group (n+1 and 2n antagonistic arms), not more", source=routing.source,
                field="cables", value=names)

    def distribute(self, tau: np.ndarray) -> tuple[np.ndarray, bool]:
        if self.h is None:
            t = self.inverse @ tau
            return t, bool(np.any(t < self.lo) or np.any(t > self.hi))
        tp = self.pinv @ tau
        h = self.h
        with np.errstate(divide="ignore", invalid="ignore"):
            a, b = (self.lo - tp) / h, (self.hi - tp) / h  # bounds on λ, per cable
        pos, neg = h > 0.0, h < 0.0
        lows = np.concatenate([a[pos], b[neg]])
        highs = np.concatenate([b[pos], a[neg]])
        zero = ~(pos | neg)
        infeasible_fixed = bool(np.any((tp[zero] < self.lo[zero]) | (tp[zero] > self.hi[zero])))
        lam_lo = float(np.max(lows)) if lows.size else -np.inf
        lam_hi = float(np.min(highs)) if highs.size else np.inf
        target = float(h @ (self.pre - tp)) / self.hh
        if lam_lo <= lam_hi and not infeasible_fixed:
            return tp + min(max(target, lam_lo), lam_hi) * h, False
        lam = 0.5 * (lam_lo + lam_hi) if np.isfinite(lam_lo + lam_hi) else target
        return np.clip(tp + lam * h, self.lo, self.hi), True


class TensionDistribution:
    """Joint torques to cable tensions and motor torques on a routing (module docstring).

    Args:
        routing: The routing (checked controllable when it was built).

    Raises:
        ModelError: a group of cables with more than one null-space dimension.
    """

    def __init__(self, routing: CableRouting) -> None:
        self.routing = routing
        self._groups = [_Group(routing, c, j) for c, j in cable_groups(routing.routing)]
        self._RT = np.array(routing.routing.T)
        self._BT = np.array(routing.motor_map.T)

    def __call__(self, tau: np.ndarray) -> Distributed:
        """The tensions for joint torques ``tau`` [N·m] (n,)."""
        tau = np.asarray(tau, dtype=float)
        t = np.empty(self.routing.n_cables)
        saturated = False
        for g in self._groups:
            tg, sat = g.distribute(tau[g.joints])
            t[g.cables] = tg
            saturated |= sat
        return Distributed(t, self._BT @ t, self._RT @ t, saturated)

    def packed(self) -> tuple[np.ndarray, ...]:
        """The groups as arrays for the compiled :func:`distribute`: (kind (G,): 0 closed,
        1 n+1; cables (G, c_max) and joints (G, n_max), padded with -1; the inverse or pinv
        of R_gᵀ (G, c_max, n_max); h (G, c_max); hᵀh (G,); t_min, t_max, pretension (c,))."""
        G = len(self._groups)
        cm = max(g.cables.size for g in self._groups)
        nm = max(g.joints.size for g in self._groups)
        kind, hh = np.zeros(G, np.int64), np.ones(G)
        cables, joints = np.full((G, cm), -1, np.int64), np.full((G, nm), -1, np.int64)
        mat, h = np.zeros((G, cm, nm)), np.zeros((G, cm))
        for i, g in enumerate(self._groups):
            cg, ng = g.cables.size, g.joints.size
            cables[i, :cg], joints[i, :ng] = g.cables, g.joints
            if g.h is None:
                mat[i, :cg, :ng] = g.inverse
            else:
                kind[i], mat[i, :cg, :ng], h[i, :cg], hh[i] = 1, g.pinv, g.h, g.hh
        r = self.routing
        return (kind, cables, joints, mat, h, hh, np.array(r.tension_min, float),
                np.array(r.tension_max, float), np.array(r.pretension, float))


@nb.njit(cache=True)
def distribute(tau, D, t, tp):
    """:meth:`TensionDistribution.__call__`'s tensions t (c,) for τ (n,) on the packed groups
    ``D`` (:meth:`TensionDistribution.packed`), compiled (the same steps; ``tp`` scratch of
    c_max). Returns whether τ was not feasible within the bounds (saturated)."""
    kind, cables, joints, mat, hs, hhs, lo, hi, pre = D
    saturated = False
    for g in range(kind.shape[0]):
        for a in range(cables.shape[1]):
            i = cables[g, a]
            if i < 0:
                break
            acc = 0.0
            for b in range(joints.shape[1]):
                jj = joints[g, b]
                if jj < 0:
                    break
                acc += mat[g, a, b] * tau[jj]
            tp[a] = acc
        if kind[g] == 0:
            for a in range(cables.shape[1]):
                i = cables[g, a]
                if i < 0:
                    break
                t[i] = tp[a]
                saturated = saturated or tp[a] < lo[i] or tp[a] > hi[i]
            continue
        lam_lo, lam_hi, fixed_bad, target = -np.inf, np.inf, False, 0.0
        for a in range(cables.shape[1]):
            i = cables[g, a]
            if i < 0:
                break
            h = hs[g, a]
            if h > 0.0:
                lam_lo = max(lam_lo, (lo[i] - tp[a]) / h)
                lam_hi = min(lam_hi, (hi[i] - tp[a]) / h)
            elif h < 0.0:
                lam_lo = max(lam_lo, (hi[i] - tp[a]) / h)
                lam_hi = min(lam_hi, (lo[i] - tp[a]) / h)
            else:
                fixed_bad = fixed_bad or tp[a] < lo[i] or tp[a] > hi[i]
            target += h * (pre[i] - tp[a])
        target /= hhs[g]
        ok = lam_lo <= lam_hi and not fixed_bad
        if ok:
            lam = min(max(target, lam_lo), lam_hi)
        else:
            lam = 0.5 * (lam_lo + lam_hi) if np.isfinite(lam_lo + lam_hi) else target
            saturated = True
        for a in range(cables.shape[1]):
            i = cables[g, a]
            if i < 0:
                break
            v = tp[a] + lam * hs[g, a]
            t[i] = v if ok else min(max(v, lo[i]), hi[i])
    return saturated
