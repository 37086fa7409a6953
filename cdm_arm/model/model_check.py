"""Is the model Pinocchio built a physical, simulable arm? Checked on the built model, not
on the XML, so links on fixed joints are judged merged into their moving parent.

Two checks, each raising :class:`ModelError` naming the body (its links) and the numbers:

* **Moving bodies** (one per joint, fixed children merged): the rotational inertia about the
  centre of mass is positive semi-definite and its principal moments satisfy the triangle
  inequality ``a + b >= c``, both within :data:`INERTIA_REL_TOL` times the largest principal
  moment of the arm's moving bodies (rounding in the file's digits, e.g. -3.5e-8 kg·m² on an
  arm whose largest moment is 0.1 kg·m², or icub's point masses written with moments of
  -5e-20, is not an error); a body of mass 0 has zero inertia (a massless frame). A thin rod
  (one principal moment 0) is physical.
* **M(q) positive definite** at the neutral pose and :data:`MASS_MATRIX_SAMPLES` poses drawn
  (seeded) inside the limits (unbounded joints in [-pi, pi]): the smallest eigenvalue must
  exceed :data:`MASS_MATRIX_REL_TOL` times the largest. Below that a joint moves (almost) no
  inertia, and ``q̈ = M⁻¹(...)`` amplifies rounding by more than 1e9: a revolute tip link with
  no ``<inertial>`` is refused here.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from ..errors import ModelError

__all__ = ["INERTIA_REL_TOL", "MASS_MATRIX_REL_TOL", "MASS_MATRIX_SAMPLES", "body_links",
           "check_moving_bodies", "check_mass_matrix", "sample_poses"]

#: Tolerance of the inertia checks, relative to the largest principal moment of the moving
#: bodies.
INERTIA_REL_TOL = 1e-6
#: M(q) counts as positive definite when eig_min > MASS_MATRIX_REL_TOL * eig_max.
MASS_MATRIX_REL_TOL = 1e-9
#: Poses sampled (besides the neutral one) for the M(q) check.
MASS_MATRIX_SAMPLES = 16


def body_links(model: pin.Model, joint_id: int) -> list[str]:
    """Names of the links carried by joint ``joint_id`` (its child link first)."""
    return [f.name for f in model.frames
            if f.type == pin.FrameType.BODY and int(f.parentJoint) == joint_id]


def _body_name(model: pin.Model, jid: int) -> str:
    links = body_links(model, jid)
    what = f"link '{links[0]}'" if links else "no link"
    if len(links) > 1:
        what += f" and {len(links) - 1} link(s) fixed to it"
    return f"body of joint '{model.names[jid]}' ({what})"


def principal_moments(inertia: pin.Inertia) -> np.ndarray:
    """Principal moments of the rotational inertia about the centre of mass [kg·m²]."""
    return np.linalg.eigvalsh(np.asarray(inertia.inertia, dtype=float))


def check_moving_bodies(model: pin.Model, source: object, repair_bound: float = 0.0) -> None:
    """Refuse a moving body whose (merged) inertia is not physical (``repair_bound``: the
    loader's repair bound, :mod:`cdm_arm.link_inertia`, for the message)."""
    per_body = [principal_moments(model.inertias[j]) for j in range(1, model.njoints)]
    tol = INERTIA_REL_TOL * max((float(np.max(np.abs(e))) for e in per_body), default=0.0)
    for jid in range(1, model.njoints):
        inertia = model.inertias[jid]
        mass = float(inertia.mass)
        eig = per_body[jid - 1]
        largest = float(np.max(np.abs(eig)))
        moments = "[" + ", ".join(f"{x:.6g}" for x in eig) + "]"
        if mass <= 0.0:
            if largest > tol:
                raise ModelError(
                    f"{_body_name(model, jid)}: mass {mass!r} with principal moments "
                    f"{moments} kg·m²: a body with inertia needs a mass > 0",
                    source=source, field="mass", value=mass,
                )
            continue
        a, b, c = eig
        # per cent of the body's largest moment
        deficit = 100.0 * (c - a - b) / largest if largest > 0 else 0.0
        fix = (f"; the triangle deficit is {deficit:.3g} % of its largest moment, beyond the "
               f"repair bound of {100 * repair_bound:g} %: fix the file, or raise the bound "
               f"to {min(25.0, math.ceil(deficit * 1.01 * 10) / 10):g} % (repair_inertia = "
               f"{min(0.25, math.ceil(deficit * 1.01 * 10) / 1000):g}, [inertia] repair in a "
               "scenario, cdm-arm check --repair-inertia) if that is rounding in the file"
               if deficit <= 25.0 else
               f"; the triangle deficit is {deficit:.3g} % of its largest moment, more than "
               "any repair takes (25 %): fix the file")
        if eig[0] < -tol:
            raise ModelError(
                f"{_body_name(model, jid)}: inertia is not positive definite (principal "
                f"moments {moments} kg·m², below -{tol:.3g} = -{INERTIA_REL_TOL:g} x the "
                f"arm's largest){fix}",
                source=source, field="inertia", value=eig.tolist(),
            )
        if a + b < c - tol:
            raise ModelError(
                f"{_body_name(model, jid)}: inertia breaks the triangle inequality "
                f"(principal moments {moments} kg·m²: {a:.6g} + {b:.6g} < {c:.6g}){fix}",
                source=source, field="inertia", value=eig.tolist(),
            )


def sample_poses(model: pin.Model, count: int = MASS_MATRIX_SAMPLES, seed: int = 0
                 ) -> np.ndarray:
    """The neutral pose (clipped into the limits) and ``count`` seeded uniform poses inside
    the limits (unbounded joints in [-pi, pi]); shape ``(count + 1, nq)``."""
    lo = np.maximum(np.asarray(model.lowerPositionLimit, dtype=float), -np.pi)
    hi = np.minimum(np.asarray(model.upperPositionLimit, dtype=float), np.pi)
    hi = np.maximum(hi, lo)
    rng = np.random.default_rng(seed)
    neutral = np.clip(np.asarray(pin.neutral(model), dtype=float), lo, hi)
    return np.vstack([neutral, rng.uniform(lo, hi, size=(count, model.nq))])


def _what_links_have(model: pin.Model, jid: int,
                     inertials: dict[str, tuple[float, tuple[float, ...]] | None]) -> str:
    """What the file gives the links of body ``jid``: no ``<inertial>``, or zero moments."""
    said = []
    for link in body_links(model, jid):
        if link not in inertials:
            continue
        got = inertials[link]
        if got is None:
            said.append(f"link '{link}' has no <inertial>")
        elif got[0] == 0.0:
            said.append(f"link '{link}' has an <inertial> of mass 0")
        elif not any(got[1]):
            said.append(f"link '{link}' has an <inertial> of mass {got[0]:g} kg whose moments "
                        "are all 0 (a point mass on the joint axis moves no inertia)")
    return "; ".join(said)


def check_mass_matrix(model: pin.Model, source: object,
                      poses: np.ndarray | None = None,
                      inertials: dict[str, tuple[float, tuple[float, ...]] | None] | None = None,
                      from_geometry: bool = False) -> float:
    """Refuse an M(q) that is not positive definite at the sampled poses; return the
    smallest ratio eig_min / eig_max seen. ``inertials`` (the file's, per link) lets the
    message say what the file gives the joint's links; ``from_geometry``: whether the loader
    already computed missing inertias from the geometry (the hint then differs)."""
    data = model.createData()
    worst = np.inf
    for q in sample_poses(model) if poses is None else poses:
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        eig, vec = np.linalg.eigh(M)
        ratio = eig[0] / eig[-1] if eig[-1] > 0 else -np.inf
        worst = min(worst, ratio)
        if ratio > MASS_MATRIX_REL_TOL:
            continue
        jid = int(np.argmax(np.abs(vec[:, 0]))) + 1
        inertia = model.inertias[jid]
        moments = ", ".join(f"{x:.6g}" for x in principal_moments(inertia))
        said = _what_links_have(model, jid, inertials or {})
        hint = ("give its links an inertia (no collision or visual shape to compute one from),"
                " or lock the joint" if from_geometry else
                "give it an inertia, or compute one from its geometry (inertia_from_geometry, "
                "[inertia] from_geometry = true in a scenario, cdm-arm check "
                "--inertia-from-geometry), or lock the joint")
        raise ModelError(
            f"M(q) is not positive definite: smallest eigenvalue {eig[0]:.3g} <= "
            f"{MASS_MATRIX_REL_TOL:g} x the largest ({eig[-1]:.3g}) at q = "
            f"[{', '.join(f'{x:.4g}' for x in q)}]; joint '{model.names[jid]}' moves (almost) "
            f"no inertia: {_body_name(model, jid)} has mass {float(inertia.mass)!r} and "
            f"principal moments [{moments}] kg·m²" + (f" ({said})" if said else "")
            + f": {hint}",
            source=source, joint=model.names[jid], value=float(eig[0]),
        )
    return float(worst)
