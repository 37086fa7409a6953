"""Link inertias made physical, on request: a slightly unphysical one repaired, a missing one
computed from the link's geometry. Each change is a notice naming the link and the numbers.

Both work on the URDF, link by link, before Pinocchio builds the model (a sum of physical
inertias is physical, so the merged bodies :mod:`cdm_arm.model_check` judges are then fine).

**Physical inertia.** A rotational inertia I about the centre of mass is that of some mass
distribution if and only if its second-moment matrix Σ = ½ tr(I) 1 − I is positive
semi-definite (Σ = ∫ ρ r rᵀ dV; Wensing, Kim and Slotine, "Linear matrix inequalities for
physically consistent inertial parameter identification", IEEE RA-L 2018). In principal
moments λ1 <= λ2 <= λ3, Σ's eigenvalues are σ_k = ½ (λ_i + λ_j − λ_k): Σ >= 0 is the triangle
inequality λ1 + λ2 >= λ3, and it implies λ >= 0.

**Repair** (:func:`repair_inertia`): the *nearest* physical inertia in the Frobenius norm of
Σ, mass and centre of mass unchanged: Σ's negative eigenvalues are set to 0 (the projection
onto the positive semi-definite cone), which keeps the principal axes. For the usual case, a
triangle deficit d = λ3 − λ1 − λ2 > 0, it raises the two smaller moments by d / 2 each and
keeps the largest. The deficit is measured relative to the body's largest moment, δ = d / λ3;
a link is repaired only when δ <= the bound asked for (:data:`DEFAULT_REPAIR_BOUND`, 2 %,
on by default, 0 turns it off), and only when d is above rounding (the model check's
tolerance, 1e-6 of the arm's largest moment, which it keeps as before); beyond the bound the
link is left as written and the model check refuses it with the numbers.

**From geometry** (:func:`inertia_from_geometry`, off by default): a link with no
``<inertial>``, a mass of 0 or all moments 0 gets the inertia of its collision shapes (its
visual shapes if it has no collision shape) of uniform ``density`` [kg/m³]: boxes, cylinders
(axis z) and spheres exactly, meshes through trimesh (volume, centroid and inertia of the
closed surface; of its convex hull when the mesh is not closed). A mass the file gives (> 0)
is kept and only distributed as the geometry says; otherwise mass = density × volume.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..errors import ModelError
from .urdf_check import parse_urdf_xml, resolve_mesh

__all__ = ["DEFAULT_DENSITY", "DEFAULT_REPAIR_BOUND", "MAX_REPAIR_BOUND", "InertiaOptions",
           "inertia_from_geometry", "nearest_physical", "repair_inertia", "triangle_deficit"]

#: Largest relative triangle deficit repaired when nothing else is asked (2 %).
DEFAULT_REPAIR_BOUND = 0.02
#: The bound may not be set above this (25 %): beyond it the file's numbers are not a
#: rounding of a physical inertia and should be fixed at the source.
MAX_REPAIR_BOUND = 0.25
#: Density [kg/m³] of :func:`inertia_from_geometry` when none is given (water; MuJoCo's
#: default too).
DEFAULT_DENSITY = 1000.0
#: Relative tolerance below which a deficit is rounding (the model check's, relative to the
#: arm's largest moment).
ROUNDING_REL_TOL = 1e-6

_KEYS = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")


@dataclass(frozen=True)
class InertiaOptions:
    """How the loader treats link inertias.

    Attributes:
        repair: Largest relative triangle deficit d / λ_max [-] repaired to the nearest
            physical inertia (0: none), at most :data:`MAX_REPAIR_BOUND`.
        from_geometry: Compute the inertia of links with none (or zero moments) from their
            collision/visual geometry.
        density: Uniform density [kg/m³] of that geometry, > 0.
    """

    repair: float = DEFAULT_REPAIR_BOUND
    from_geometry: bool = False
    density: float = DEFAULT_DENSITY

    def __post_init__(self) -> None:
        r, d = self.repair, self.density
        if isinstance(r, bool) or not isinstance(r, int | float) or not 0 <= r <= MAX_REPAIR_BOUND:
            raise ModelError(f"must be a number in [0, {MAX_REPAIR_BOUND:g}] (a fraction of the "
                             f"largest moment; 0 repairs nothing), got {r!r}",
                             field="repair_inertia", value=r)
        if not isinstance(self.from_geometry, bool):
            raise ModelError(f"must be true or false, got {self.from_geometry!r}",
                             field="inertia_from_geometry", value=self.from_geometry)
        if isinstance(d, bool) or not isinstance(d, int | float) or not (0 < d < np.inf):
            raise ModelError(f"must be a finite number > 0 [kg/m³], got {d!r}",
                             field="density", value=d)


def _tensor(values: Sequence[float]) -> np.ndarray:
    ixx, ixy, ixz, iyy, iyz, izz = values
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], dtype=float)


def triangle_deficit(inertia: np.ndarray) -> float:
    """d = max(0, λ_max − λ_a − λ_b) = max(0, −2 σ_min) [kg·m²] of a rotational inertia."""
    sigma = np.linalg.eigvalsh(0.5 * np.trace(inertia) * np.eye(3) - inertia)
    return max(0.0, -2.0 * float(sigma[0]))


def nearest_physical(inertia: np.ndarray) -> np.ndarray:
    """The physical rotational inertia nearest to ``inertia`` (3x3, symmetric) in the
    Frobenius norm of Σ = ½ tr(I) 1 − I: Σ's negative eigenvalues set to 0 (see the module
    docstring). Returns ``inertia`` itself when it is physical."""
    inertia = 0.5 * (inertia + inertia.T)
    sigma = 0.5 * np.trace(inertia) * np.eye(3) - inertia
    w, v = np.linalg.eigh(sigma)
    if w[0] >= 0.0:
        return inertia
    sigma = (v * np.maximum(w, 0.0)) @ v.T
    return np.trace(sigma) * np.eye(3) - sigma  # I = tr(Σ) 1 − Σ


def _moments(inertia: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.6g}" for x in np.linalg.eigvalsh(inertia)) + "]"


def _set_inertia(inertial: ET.Element, inertia: np.ndarray) -> None:
    el = inertial.find("inertia")
    assert el is not None  # checked by check_urdf_text
    for key, (i, j) in zip(_KEYS, ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)),
                           strict=True):
        el.set(key, repr(float(inertia[i, j])))


def repair_inertia(root: ET.Element, bound: float, arm_largest: float) -> list[str]:
    """Repair, in the tree ``root``, every link inertia whose triangle deficit is above
    rounding (:data:`ROUNDING_REL_TOL` × ``arm_largest`` [kg·m²]) and at most ``bound`` of its
    largest moment; one notice per link repaired."""
    notices = []
    for link in root.findall("link"):
        inertial = link.find("inertial")
        if inertial is None or inertial.find("inertia") is None:
            continue
        el = inertial.find("inertia")
        inertia = _tensor([float(el.get(k, "0")) for k in _KEYS])  # type: ignore[union-attr]
        largest = float(np.max(np.abs(np.linalg.eigvalsh(inertia))))
        d = triangle_deficit(inertia)
        if d <= ROUNDING_REL_TOL * arm_largest or largest == 0.0 or d > bound * largest:
            continue  # rounding (the model check takes it), or beyond the bound (it refuses)
        new = nearest_physical(inertia)
        _set_inertia(inertial, new)
        notices.append(
            f"link '{link.get('name')}': inertia repaired (triangle inequality broken by "
            f"{100 * d / largest:.3g} % of its largest moment, within the repair bound "
            f"{100 * bound:g} %): principal moments {_moments(inertia)} -> {_moments(new)} "
            "kg·m² (nearest physical inertia; mass and centre of mass unchanged)")
    return notices


# ---------------------------------------------------------------------- from geometry
def _origin(element: ET.Element) -> pin.SE3:
    origin = element.find("origin")
    xyz = [float(x) for x in (origin.get("xyz", "0 0 0") if origin is not None
                              else "0 0 0").split()]
    rpy = [float(x) for x in (origin.get("rpy", "0 0 0") if origin is not None
                              else "0 0 0").split()]
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.array(xyz))


def _shape_inertia(geometry: ET.Element, urdf_path: Path, package_dirs: tuple[str, ...],
                   link: str, source: object) -> tuple[pin.Inertia, str] | None:
    """Inertia of one shape at density 1 (mass = volume) in its own frame, and what it was;
    ``None`` for a shape without volume (a mesh file not found is an error)."""
    shape = next(iter(geometry), None)
    if shape is None:
        return None
    tag = shape.tag
    if tag == "box":
        x, y, z = (float(v) for v in shape.get("size", "0 0 0").split())
        return pin.Inertia.FromBox(x * y * z, x, y, z), f"box {x:g} x {y:g} x {z:g} m"
    if tag == "cylinder":
        r, h = float(shape.get("radius", "0")), float(shape.get("length", "0"))
        return pin.Inertia.FromCylinder(np.pi * r * r * h, r, h), f"cylinder r {r:g} m, " \
            f"length {h:g} m"
    if tag == "sphere":
        r = float(shape.get("radius", "0"))
        return pin.Inertia.FromSphere(4.0 / 3.0 * np.pi * r**3, r), f"sphere r {r:g} m"
    if tag == "mesh":
        uri = shape.get("filename", "")
        path = resolve_mesh(uri, urdf_path, package_dirs)
        if path is None:
            raise ModelError(f"link '{link}': inertia from geometry needs its mesh, which is "
                             f"not found: {uri} (give --package-dir / package_dirs, or a "
                             "primitive collision shape)", source=source, value=uri)
        scale = [float(v) for v in shape.get("scale", "1 1 1").split()]
        return _mesh_inertia(path, scale, link, source)
    return None


def _mesh_inertia(path: Path, scale: list[float], link: str, source: object
                  ) -> tuple[pin.Inertia, str] | None:
    import trimesh

    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as exc:  # trimesh raises many types for a bad file
        raise ModelError(f"link '{link}': cannot read mesh {path.name} for its inertia: {exc}",
                         source=source, value=str(path)) from None
    mesh.apply_scale(scale if len(scale) == 3 else scale[0])
    what = f"mesh {path.name}"
    if not mesh.is_watertight:
        mesh = mesh.convex_hull
        what += " (not closed: its convex hull)"
    volume = float(mesh.volume)
    if not volume > 0.0:
        return None
    # trimesh: mass properties at density 1, inertia about the centre of mass, mesh axes
    return pin.Inertia(volume, np.array(mesh.center_mass), np.array(mesh.moment_inertia)), what


def _needs_inertia(link: ET.Element) -> str | None:
    """Why the link needs an inertia from geometry (``None``: it has one)."""
    inertial = link.find("inertial")
    if inertial is None:
        return "no <inertial>"
    mass = float(inertial.find("mass").get("value"))  # type: ignore[union-attr]
    el = inertial.find("inertia")
    moments = [float(el.get(k, "0")) for k in _KEYS]  # type: ignore[union-attr]
    if mass == 0.0:
        return "mass 0"
    if not any(moments):
        return f"mass {mass:g} kg with all moments 0"
    return None


def inertia_from_geometry(root: ET.Element, density: float, urdf_path: Path,
                          package_dirs: tuple[str, ...], source: object) -> list[str]:
    """Write, in the tree ``root``, an ``<inertial>`` computed from the geometry for each link
    that has no inertia (see the module docstring); one notice per link changed."""
    notices = []
    for link in root.findall("link"):
        why = _needs_inertia(link)
        if why is None:
            continue
        name = link.get("name", "")
        shapes = []
        for kind in ("collision", "visual"):
            for element in link.findall(kind):
                geometry = element.find("geometry")
                got = (None if geometry is None else
                       _shape_inertia(geometry, urdf_path, package_dirs, name, source))
                if got is not None:
                    shapes.append((_origin(element).act(got[0]), got[1]))
            if shapes:
                break
        if not shapes:
            continue  # a frame link: nothing to compute from (the model check judges it)
        unit = shapes[0][0]
        for inertia, _ in shapes[1:]:
            unit = unit + inertia
        inertial = link.find("inertial")
        mass_el = None if inertial is None else inertial.find("mass")
        given = 0.0 if mass_el is None else float(mass_el.get("value", "0"))
        volume = float(unit.mass)
        mass = given if given > 0 else density * volume
        scaled = pin.Inertia(mass, unit.lever, unit.inertia * (mass / volume))
        if inertial is not None:
            link.remove(inertial)
        inertial = ET.Element("inertial")
        ET.SubElement(inertial, "origin", {"xyz": " ".join(repr(float(x)) for x in
                                                          scaled.lever), "rpy": "0 0 0"})
        ET.SubElement(inertial, "mass", {"value": repr(mass)})
        ET.SubElement(inertial, "inertia", dict.fromkeys(_KEYS, "0"))
        _set_inertia(inertial, np.asarray(scaled.inertia))
        link.insert(0, inertial)
        source_of_mass = ("the file's mass" if given > 0 else
                          f"density {density:g} kg/m³ x volume {volume:.4g} m³")
        kinds = "; ".join(w for _, w in shapes)
        com = ", ".join(f"{x:.4g}" for x in scaled.lever)
        notices.append(
            f"INERTIA COMPUTED FROM GEOMETRY for link '{name}' (it had {why}): mass "
            f"{mass:.4g} kg ({source_of_mass}), centre of mass [{com}] m, principal moments "
            f"{_moments(np.asarray(scaled.inertia))} kg·m², from {kinds}")
    return notices


def physical_text(text: str, options: InertiaOptions, urdf_path: Path,
                  package_dirs: tuple[str, ...], source: object,
                  inertials: dict[str, tuple[float, tuple[float, ...]] | None]
                  ) -> tuple[str, list[str]]:
    """``text`` with the link inertias changed as ``options`` ask, and the notices (the text
    unchanged when nothing was)."""
    largest = max((float(np.max(np.abs(np.linalg.eigvalsh(_tensor(v[1])))))
                   for v in inertials.values() if v is not None), default=0.0)
    root = parse_urdf_xml(text, source)[0]
    notices = []
    if options.from_geometry:
        notices += inertia_from_geometry(root, options.density, urdf_path, package_dirs,
                                         source)
    if options.repair > 0:
        notices += repair_inertia(root, options.repair, largest)
    if not notices:
        return text, []
    return ET.tostring(root, encoding="unicode"), notices
