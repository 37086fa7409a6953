"""Strict structural checks of URDF text, before Pinocchio sees it.

urdfdom (under Pinocchio) and yourdfpy recover silently from some broken files; we refuse
instead, with the file, the element and the value named. Checks: well-formed XML, a ``<robot>``
root, unique link and joint names, joints whose parent and child links exist, a tree (no link
with two parents, no loop), limits on revolute and prismatic joints, finite positive masses,
and physically consistent inertias (positive definite, triangle inequality).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ModelError

__all__ = ["UrdfSummary", "check_urdf_text", "missing_meshes"]

_JOINT_TYPES = {"revolute", "continuous", "prismatic", "fixed", "floating", "planar"}


@dataclass(frozen=True)
class UrdfSummary:
    """What the checks learnt about the file.

    Attributes:
        robot_name: The ``name`` attribute of ``<robot>``.
        mesh_files: Every ``<mesh filename=...>`` in the file, in order.
        joint_types: ``{joint_name: type}``.
    """

    robot_name: str
    mesh_files: tuple[str, ...] = field(default=())
    joint_types: dict[str, str] = field(default_factory=dict)


def _float(text: str | None, source: object, what: str) -> float:
    try:
        return float(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ModelError(f"{what} is not a number: {text!r}", source=source, value=text) from None


def _check_inertial(link: ET.Element, name: str, source: object) -> None:
    inertial = link.find("inertial")
    if inertial is None:
        return
    mass_el = inertial.find("mass")
    if mass_el is None:
        raise ModelError(f"link '{name}': <inertial> without <mass>", source=source)
    mass = _float(mass_el.get("value"), source, f"link '{name}' mass")
    inertia_el = inertial.find("inertia")
    keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    if (
        mass == 0.0
        and inertia_el is not None
        and all(
            _float(inertia_el.get(k, "0"), source, f"link '{name}' inertia {k}") == 0.0
            for k in keys
        )
    ):
        return  # a massless frame written as an all-zero <inertial> (UR5's ee_link does this)
    if not math.isfinite(mass) or mass <= 0.0:
        raise ModelError(
            f"link '{name}': mass must be finite and > 0, got {mass!r}",
            source=source,
            field="mass",
            value=mass,
        )
    if inertia_el is None:
        raise ModelError(f"link '{name}': <inertial> without <inertia>", source=source)
    vals = {k: _float(inertia_el.get(k, "0"), source, f"link '{name}' inertia {k}") for k in keys}
    bad = [k for k, v in vals.items() if not math.isfinite(v)]
    if bad:
        raise ModelError(
            f"link '{name}': inertia {bad[0]} is not finite ({vals[bad[0]]!r})",
            source=source,
            field="inertia",
            value=vals[bad[0]],
        )
    inertia = np.array(
        [
            [vals["ixx"], vals["ixy"], vals["ixz"]],
            [vals["ixy"], vals["iyy"], vals["iyz"]],
            [vals["ixz"], vals["iyz"], vals["izz"]],
        ]
    )
    eig = np.linalg.eigvalsh(inertia)
    scale = max(float(np.max(np.abs(eig))), 1e-300)
    if eig[0] <= 1e-12 * scale or eig[0] <= 0.0:
        raise ModelError(
            f"link '{name}': inertia is not positive definite (principal moments {eig.tolist()})",
            source=source,
            field="inertia",
            value=eig.tolist(),
        )
    tol = 1e-9 * scale
    a, b, c = eig
    if a + b < c - tol:
        raise ModelError(
            f"link '{name}': inertia breaks the triangle inequality "
            f"(principal moments {eig.tolist()}: {a:.6g} + {b:.6g} < {c:.6g})",
            source=source,
            field="inertia",
            value=eig.tolist(),
        )


def check_urdf_text(text: str, source: object) -> UrdfSummary:
    """Check URDF text; raise :class:`ModelError` naming ``source`` on the first problem."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        line, col = exc.position
        reason = str(exc).split(":", 1)[0]  # expat's message, without its own position
        raise ModelError(
            f"malformed XML at line {line}, column {col}: {reason}", source=source
        ) from None
    if root.tag != "robot":
        raise ModelError(
            f"not a URDF: the root element is <{root.tag}>, not <robot>", source=source
        )

    links: dict[str, ET.Element] = {}
    for link in root.findall("link"):
        name = link.get("name")
        if not name:
            raise ModelError("a <link> has no name", source=source)
        if name in links:
            raise ModelError(f"duplicate link name '{name}'", source=source, value=name)
        links[name] = link
    if not links:
        raise ModelError("the URDF has no <link>", source=source)

    joints: dict[str, str] = {}
    parent_of: dict[str, str] = {}
    children: dict[str, list[str]] = {name: [] for name in links}
    for joint in root.findall("joint"):
        name = joint.get("name")
        if not name:
            raise ModelError("a <joint> has no name", source=source)
        if name in joints:
            raise ModelError(
                f"duplicate joint name '{name}'", source=source, joint=name, value=name
            )
        jtype = joint.get("type")
        if jtype not in _JOINT_TYPES:
            raise ModelError(
                f"unknown joint type {jtype!r}",
                source=source,
                joint=name,
                field="type",
                value=jtype,
            )
        joints[name] = jtype
        parent_el, child_el = joint.find("parent"), joint.find("child")
        parent = parent_el.get("link") if parent_el is not None else None
        child = child_el.get("link") if child_el is not None else None
        for role, link_name in (("parent", parent), ("child", child)):
            if link_name is None:
                raise ModelError(f"joint has no <{role} link=...>", source=source, joint=name)
            if link_name not in links:
                raise ModelError(
                    f"{role} link '{link_name}' does not exist",
                    source=source,
                    joint=name,
                    field=role,
                    value=link_name,
                )
        if child in parent_of:
            raise ModelError(
                f"link '{child}' has two parent joints ('{parent_of[child]}' and '{name}'): "
                "a kinematic loop, not a tree",
                source=source,
                joint=name,
                value=child,
            )
        parent_of[child] = name
        children[parent].append(child)  # type: ignore[index]
        if jtype in ("revolute", "prismatic"):
            limit = joint.find("limit")
            if limit is None or limit.get("lower") is None or limit.get("upper") is None:
                raise ModelError(
                    f"{jtype} joint without <limit lower=... upper=...>",
                    source=source,
                    joint=name,
                    field="limit",
                )
            lo = _float(limit.get("lower"), source, f"joint '{name}' lower limit")
            hi = _float(limit.get("upper"), source, f"joint '{name}' upper limit")
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo >= hi:
                raise ModelError(
                    f"limits must be finite with lower < upper, got [{lo}, {hi}]",
                    source=source,
                    joint=name,
                    field="limit",
                    value=(lo, hi),
                )
        if jtype != "fixed":
            axis = joint.find("axis")
            if axis is not None:
                xyz = [
                    _float(s, source, f"joint '{name}' axis") for s in axis.get("xyz", "").split()
                ]
                if len(xyz) != 3 or not all(map(math.isfinite, xyz)) or np.linalg.norm(xyz) == 0:
                    raise ModelError(
                        f"axis must be three finite numbers, not all zero, got {axis.get('xyz')!r}",
                        source=source,
                        joint=name,
                        field="axis",
                        value=axis.get("xyz"),
                    )

    roots = [name for name in links if name not in parent_of]
    if len(roots) != 1:
        reason = "a kinematic loop" if not roots else f"several root links {roots}"
        raise ModelError(f"the links do not form one tree: {reason}", source=source, value=roots)
    # Every link must be reachable from the root (a loop not through the root is unreachable).
    seen, stack = set(), [roots[0]]
    while stack:
        link_name = stack.pop()
        seen.add(link_name)
        stack.extend(children[link_name])
    unreachable = sorted(set(links) - seen)
    if unreachable:
        raise ModelError(
            f"link(s) {unreachable} are not reachable from the root '{roots[0]}': a kinematic loop",
            source=source,
            value=unreachable,
        )

    for name, link in links.items():
        _check_inertial(link, name, source)

    meshes = tuple(m.get("filename", "") for m in root.iter("mesh"))
    return UrdfSummary(
        robot_name=root.get("name", Path(str(source)).stem), mesh_files=meshes, joint_types=joints
    )


def missing_meshes(
    summary: UrdfSummary, urdf_path: Path, package_dirs: tuple[str, ...] = ()
) -> list[str]:
    """Mesh files of the URDF that do not exist (fine for dynamics, a warning for viewers).

    ``package://pkg/rest`` is looked up as ``<d>/pkg/rest`` and ``<d>/rest`` for each of
    ``package_dirs`` and their two parent folders; relative paths against the URDF's folder;
    ``file://`` stripped."""
    missing = []
    for uri in summary.mesh_files:
        if uri.startswith("package://"):
            rest = uri[len("package://") :]
            tail = rest.split("/", 1)[1] if "/" in rest else rest
            roots = [a for d in package_dirs for a in (Path(d), *list(Path(d).parents)[:2])]
            candidates = [r / rest for r in roots] + [r / tail for r in roots]
            candidates.append(urdf_path.parent / tail)
        else:
            path = Path(uri.removeprefix("file://"))
            candidates = [path if path.is_absolute() else urdf_path.parent / path]
        if not any(c.is_file() for c in candidates):
            missing.append(uri)
    return missing
