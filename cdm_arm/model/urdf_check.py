"""Strict structural checks of URDF text, before Pinocchio sees it.

urdfdom (under Pinocchio) and yourdfpy recover silently from some broken files (an entity it
does not expand becomes mass 0, a ``nan`` origin is taken as is); we refuse instead, with the
file, the element and the value named. Checks: well-formed XML without a DTD or entity
declaration, a ``<robot>`` root, unique link and joint names, joints whose parent and child
links exist, a tree (no link with two parents, no loop), limits on revolute and prismatic
joints, finite origins and axes, finite non-negative masses and finite inertia entries.

Whether the inertias make a physical, simulable arm is decided on the model Pinocchio builds
(:mod:`cdm_arm.model.model_check`): a massless frame link on a fixed joint is fine once merged into
its moving parent, so it is not refused here.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from xml.parsers import expat

from ..errors import ModelError
from ..names import BadName, check_text, shorten

__all__ = ["JointInfo", "UrdfSummary", "check_urdf_text", "missing_meshes", "parse_urdf_xml",
           "resolve_mesh"]

_JOINT_TYPES = {"revolute", "continuous", "prismatic", "fixed", "floating", "planar"}


@dataclass(frozen=True)
class JointInfo:
    """One ``<joint>`` of the file.

    Attributes:
        name: The joint's name.
        type: ``revolute``, ``continuous``, ``prismatic``, ``fixed``, ``floating`` or ``planar``.
        parent, child: Names of its parent and child links.
        limits: ``(lower, upper)`` [rad or m] for revolute and prismatic joints, else ``None``.
        mimic: Name of the joint it mimics (``<mimic joint=...>``), or ``None``.
    """

    name: str
    type: str
    parent: str
    child: str
    limits: tuple[float, float] | None = None
    mimic: str | None = None


@dataclass(frozen=True)
class UrdfSummary:
    """What the checks learnt about the file.

    Attributes:
        robot_name: The ``name`` attribute of ``<robot>``.
        mesh_files: Every ``<mesh filename=...>`` in the file, in order.
        joint_types: ``{joint_name: type}``.
        joints: ``{joint_name: JointInfo}``, in file order.
        root_link: Name of the tree's root link.
        notices: One line per leniency of the XML reading (:func:`parse_urdf_xml`).
        inertials: ``{link: (mass [kg], (ixx, ixy, ixz, iyy, iyz, izz) [kg·m²])}`` as the
            file writes them, ``None`` for a link without ``<inertial>``.
    """

    robot_name: str
    mesh_files: tuple[str, ...] = field(default=())
    joint_types: dict[str, str] = field(default_factory=dict)
    joints: dict[str, JointInfo] = field(default_factory=dict)
    root_link: str = ""
    notices: tuple[str, ...] = ()
    inertials: dict[str, tuple[float, tuple[float, ...]] | None] = field(default_factory=dict)

    def children_of(self, joint: str) -> list[str]:
        """Joints whose parent link is the child link of ``joint``."""
        child = self.joints[joint].child
        return [j.name for j in self.joints.values() if j.parent == child]

    def parent_joint_of(self, joint: str) -> str | None:
        """The joint whose child link is the parent link of ``joint`` (``None`` at the root)."""
        parent = self.joints[joint].parent
        return next((j.name for j in self.joints.values() if j.child == parent), None)


def _float(text: str | None, source: object, what: str) -> float:
    try:
        return float(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ModelError(f"{what} is not a number: {text!r}", source=source, value=text) from None


def _numbers(text: str | None, count: int, source: object, what: str, default: str) -> list[float]:
    """``count`` finite numbers from a space-separated attribute, or a ModelError naming it."""
    raw = default if text is None else text
    values = [_float(s, source, what) for s in raw.split()]
    if len(values) != count or not all(map(math.isfinite, values)):
        raise ModelError(f"{what} must be {count} finite numbers, got {raw!r}",
                         source=source, value=raw)
    return values


def _check_origin(element: ET.Element, source: object, where: str) -> None:
    origin = element.find("origin")
    if origin is not None:
        _numbers(origin.get("xyz"), 3, source, f"{where} origin xyz", "0 0 0")
        _numbers(origin.get("rpy"), 3, source, f"{where} origin rpy", "0 0 0")


def _check_inertial(link: ET.Element, name: str, source: object) -> None:
    """Masses finite and >= 0, inertia entries finite, origin finite. Zero or singular
    inertias are judged on the built model, where fixed links are merged."""
    inertial = link.find("inertial")
    if inertial is None:
        return
    _check_origin(inertial, source, f"link '{name}' inertial")
    mass_el = inertial.find("mass")
    if mass_el is None:
        raise ModelError(f"link '{name}': <inertial> without <mass>", source=source)
    mass = _float(mass_el.get("value"), source, f"link '{name}' mass")
    if not math.isfinite(mass) or mass < 0.0:
        raise ModelError(
            f"link '{name}': mass must be finite and >= 0, got {mass!r}",
            source=source,
            field="mass",
            value=mass,
        )
    inertia_el = inertial.find("inertia")
    if inertia_el is None:
        raise ModelError(f"link '{name}': <inertial> without <inertia>", source=source)
    for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
        v = _float(inertia_el.get(k, "0"), source, f"link '{name}' inertia {k}")
        if not math.isfinite(v):
            raise ModelError(
                f"link '{name}': inertia {k} is not finite ({v!r})",
                source=source,
                field="inertia",
                value=v,
            )


def _inertial_of(link: ET.Element) -> tuple[float, tuple[float, ...]] | None:
    """(mass, six inertia entries) of a checked link's ``<inertial>``, ``None`` without one."""
    inertial = link.find("inertial")
    if inertial is None:
        return None
    inertia = inertial.find("inertia")
    return (float(inertial.find("mass").get("value")),  # type: ignore[union-attr]
            tuple(float(inertia.get(k, "0")) for k in  # type: ignore[union-attr]
                  ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")))


class _StopParsing(Exception):
    pass


def _refuse_dtd(text: str, source: object) -> None:
    """A DOCTYPE (hence any entity) is refused: Python's parser expands internal entities,
    urdfdom does not (``&m;`` becomes mass 0 with an error line on stderr)."""
    found: list[str] = []

    def doctype(name: str, *_: object) -> None:
        found.append(f"<!DOCTYPE {name}>")
        raise _StopParsing  # before any entity is declared, let alone expanded

    parser = expat.ParserCreate()
    parser.StartDoctypeDeclHandler = doctype
    try:
        parser.Parse(text, True)
    except (expat.ExpatError, _StopParsing):
        pass  # malformed XML: ElementTree reports it with its position
    if found:
        raise ModelError(
            f"DTD/entity declarations are not supported ({found[0]} at the top of the file): "
            "urdfdom does not expand entities; write the values out",
            source=source,
            value=found[0],
        )


def _check_name(name: str | None, element: str, source: object, optional: bool = False
                ) -> None:
    """A robot, link or joint name is text of at most :data:`cdm_arm.names.NAME_MAX`
    characters without control characters (:func:`cdm_arm.names.check_text`). Any other
    character is allowed (vendor files use ``-``, ``.``, spaces, ``/``): names are escaped
    where shown and slugged where they name a file."""
    if name is None and optional:
        return
    try:
        check_text(name, f"<{element}> name")
    except BadName as exc:
        raise ModelError(str(exc), source=source, field=f"{element}.name",
                         value=shorten(name)) from None


#: Entity references XML predefines (any other, without a DTD, is text to tinyxml2).
_PREDEFINED = re.compile(r"&(?!(?:amp|lt|gt|quot|apos|#[0-9]+|#x[0-9a-fA-F]+);)")


def _expat_tree(data: bytes) -> tuple[ET.Element, dict[str, int], set[str]]:
    """Parse with expat without namespace processing: the tree, the prefixes used (with the
    first line of each) and the prefixes declared (``xmlns:p``)."""
    builder = ET.TreeBuilder()
    parser = expat.ParserCreate()  # no namespace_separator: prefixes stay part of the names
    parser.buffer_text = True
    used: dict[str, int] = {}
    declared: set[str] = set()

    def start(name: str, attrs: dict[str, str]) -> None:
        for key in (name, *attrs):
            head, sep, _ = key.partition(":")
            if sep and head not in ("xml", "xmlns"):
                used.setdefault(head, parser.CurrentLineNumber)
        declared.update(k.split(":", 1)[1] for k in attrs if k.startswith("xmlns:"))
        builder.start(name, attrs)

    parser.StartElementHandler = start
    parser.EndElementHandler = builder.end
    parser.CharacterDataHandler = builder.data
    try:
        parser.Parse(data, True)
    except expat.ExpatError as exc:
        exc.byte_index = parser.ErrorByteIndex  # type: ignore[attr-defined]
        raise
    return builder.close(), used, declared


def parse_urdf_xml(text: str, source: object) -> tuple[ET.Element, tuple[str, ...]]:
    """The element tree of URDF text, read as urdfdom's parser (tinyxml2) reads it, and one
    notice per leniency used.

    tinyxml2 does not process XML namespaces: ``<drake:acceleration>`` or
    ``gazebo:reference="x"`` are plain names to it, declared or not (vendor files carry
    simulator extensions, often without their ``xmlns:`` declaration). This parser is expat
    without namespace processing, so such names are kept as written (a notice names the
    undeclared prefixes). What else tinyxml2 takes and urdfdom then reads, this reads the same
    way, each with a notice: whitespace or a byte-order mark before the XML declaration
    (skipped); a ``&`` that starts no predefined entity (``&nbsp;``, ``A & B``: text, as
    written); anything after the root element (urdfdom reads the first ``<robot>``: ignored).
    Other XML that is not well-formed (an unclosed or mismatched tag, a duplicate attribute,
    ``<`` in an attribute) is refused with the line and column of the first problem.
    """
    notices: list[str] = []
    stripped = text.lstrip("\ufeff \t\r\n")
    if stripped.startswith("<?xml") and len(stripped) != len(text):
        notices.append(f"skipped {len(text) - len(stripped)} character(s) of whitespace before "
                       "the XML declaration (as urdfdom does)")
        text = stripped
    data = text.encode("utf-8")
    first: expat.ExpatError | None = None
    fixed: set[int] = set()
    while True:
        try:
            root, used, declared = _expat_tree(data)
            break
        except expat.ExpatError as exc:
            first = first or exc
            code = exc.code
            if code == expat.errors.codes[expat.errors.XML_ERROR_JUNK_AFTER_DOC_ELEMENT] \
                    and code not in fixed:
                fixed.add(code)
                notices.append(f"ignored what follows the root element from line {exc.lineno}, "
                               "column " f"{exc.offset + 1} (urdfdom reads the first <robot>)")
                data = data[:exc.byte_index]  # type: ignore[attr-defined]
                continue
            escaped = _PREDEFINED.sub("&amp;", data.decode("utf-8"))
            if "&" not in fixed and escaped.encode("utf-8") != data:
                fixed.add("&")  # type: ignore[arg-type]
                notices.append(f"read '&' that starts no XML entity as text, as urdfdom does "
                               f"(first at line {exc.lineno})")
                data = escaped.encode("utf-8")
                continue
            reason = expat.errors.messages[first.code]
            raise ModelError(
                f"malformed XML at line {first.lineno}, column {first.offset + 1}: {reason}",
                source=source,
            ) from None
    undeclared = {p: line for p, line in used.items() if p not in declared}
    if undeclared:
        listed = ", ".join(f"'{p}:' (line {line})" for p, line in undeclared.items())
        notices.append(f"undeclared XML namespace prefix(es) {listed}: read as plain names, "
                       "as urdfdom does (no xmlns declaration needed)")
    return root, tuple(notices)


def check_urdf_text(text: str, source: object) -> UrdfSummary:
    """Check URDF text; raise :class:`ModelError` naming ``source`` on the first problem."""
    _refuse_dtd(text, source)
    root, xml_notices = parse_urdf_xml(text, source)
    if root.tag != "robot":
        raise ModelError(
            f"not a URDF: the root element is <{root.tag}>, not <robot>", source=source
        )

    _check_name(root.get("name"), "robot", source, optional=True)
    links: dict[str, ET.Element] = {}
    for link in root.findall("link"):
        name = link.get("name")
        if not name:
            raise ModelError("a <link> has no name", source=source)
        _check_name(name, "link", source)
        if name in links:
            raise ModelError(f"duplicate link name '{name}'", source=source, value=name)
        links[name] = link
    if not links:
        raise ModelError("the URDF has no <link>", source=source)

    joints: dict[str, JointInfo] = {}
    parent_of: dict[str, str] = {}
    children: dict[str, list[str]] = {name: [] for name in links}
    for joint in root.findall("joint"):
        name = joint.get("name")
        if not name:
            raise ModelError("a <joint> has no name", source=source)
        _check_name(name, "joint", source)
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
        _check_origin(joint, source, f"joint '{name}'")
        limits = None
        if jtype in ("revolute", "prismatic"):
            limit = joint.find("limit")
            if limit is None:
                raise ModelError(
                    f"{jtype} joint without <limit lower=... upper=...>",
                    source=source,
                    joint=name,
                    field="limit",
                )
            # urdfdom takes a missing lower or upper as 0 (centauro's wheels give neither).
            lo = _float(limit.get("lower", "0"), source, f"joint '{name}' lower limit")
            hi = _float(limit.get("upper", "0"), source, f"joint '{name}' upper limit")
            # [0, 0] is how several vendor files say "no limits": the loader drops them.
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi or (lo == hi != 0.0):
                raise ModelError(
                    f"limits must be finite with lower < upper, got [{lo}, {hi}]",
                    source=source,
                    joint=name,
                    field="limit",
                    value=(lo, hi),
                )
            limits = (lo, hi)
        if jtype != "fixed":
            axis = joint.find("axis")
            if axis is not None:
                xyz = [
                    _float(s, source, f"joint '{name}' axis") for s in axis.get("xyz", "").split()
                ]
                if len(xyz) != 3 or not all(map(math.isfinite, xyz)) or not any(xyz):
                    raise ModelError(
                        f"axis must be three finite numbers, not all zero, got {axis.get('xyz')!r}",
                        source=source,
                        joint=name,
                        field="axis",
                        value=axis.get("xyz"),
                    )
        mimic_el = joint.find("mimic")
        mimic = mimic_el.get("joint") if mimic_el is not None else None
        joints[name] = JointInfo(name, jtype, parent, child, limits, mimic)  # type: ignore[arg-type]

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
        for kind in ("visual", "collision"):
            for element in link.findall(kind):
                _check_origin(element, source, f"link '{name}' {kind}")

    meshes = tuple(m.get("filename", "") for m in root.iter("mesh"))
    return UrdfSummary(
        robot_name=root.get("name", Path(str(source)).stem),
        mesh_files=meshes,
        joint_types={name: j.type for name, j in joints.items()},
        joints=joints,
        root_link=roots[0],
        notices=xml_notices,
        inertials={name: _inertial_of(link) for name, link in links.items()},
    )


def resolve_mesh(uri: str, urdf_path: Path, package_dirs: tuple[str, ...] = ()) -> Path | None:
    """The file a mesh URI names, or ``None`` when it cannot be found.

    ``package://pkg/rest`` is looked up as ``<d>/pkg/rest`` and ``<d>/rest`` for each of
    ``package_dirs`` and their two parent folders, then as ``rest`` beside the URDF;
    relative paths against the URDF's folder; ``file://`` stripped."""
    if uri.startswith("package://"):
        rest = uri[len("package://") :]
        tail = rest.split("/", 1)[1] if "/" in rest else rest
        roots = [a for d in package_dirs for a in (Path(d), *list(Path(d).parents)[:2])]
        candidates = [r / rest for r in roots] + [r / tail for r in roots]
        candidates.append(urdf_path.parent / tail)
    else:
        path = Path(uri.removeprefix("file://"))
        candidates = [path if path.is_absolute() else urdf_path.parent / path]
    return next((c for c in candidates if c.is_file()), None)


def missing_meshes(
    summary: UrdfSummary, urdf_path: Path, package_dirs: tuple[str, ...] = ()
) -> list[str]:
    """Mesh files of the URDF that do not exist (fine for dynamics, a warning for viewers),
    each once, in file order (see :func:`resolve_mesh` for where they are looked up)."""
    missing: list[str] = []
    for uri in summary.mesh_files:
        if uri not in missing and resolve_mesh(uri, urdf_path, package_dirs) is None:
            missing.append(uri)
    return missing
