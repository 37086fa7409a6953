"""URDF text -> the Pinocchio model cdm_arm simulates, with every change it makes said.

Pinocchio builds the rigid-link model; the loader changes only what the plant cannot take
as is, by documented rules, and returns a notice for each change:

* **Continuous joints** become revolute joints with unbounded angle (``q`` is one angle per
  joint, where Pinocchio's continuous joint would use ``(cos q, sin q)``); the dynamics are
  the same. **Limits [0, 0]** on a revolute or prismatic joint (how several vendor files say
  "no limits") are dropped the same way.
* **End-effector joints are locked** at their neutral position (0) by
  :func:`end_effector_joints`: a moving joint whose name holds one of
  :data:`END_EFFECTOR_WORDS` as a whole word (names are split at ``_``, ``-``, ``.``, digits
  and lower-to-upper case changes: ``panda_finger_joint1`` -> panda, finger, joint, 1), whose
  every moving descendant does too, and which hangs below a moving joint that does not
  (so a robot that is only a finger keeps its joints). ``lock=`` adds joints, ``keep=``
  removes joints from the rule's set.
* **<mimic> joints** follow their leader: when the leader is locked they are locked too. A
  mimic joint left in the model is refused (cdm_arm gives each joint its own cable; it does
  not simulate coupled joints), never made silently independent.
* **Links on fixed joints** are merged by Pinocchio into the moving body they hang on (their
  mass and inertia add up); they are listed, not changed.

urdfdom's own ``Error:`` lines (it prints them and goes on, e.g. with a mass of 0) are caught
and refuse the file, in the one-line message.
"""

from __future__ import annotations

import math
import os
import re
import sys
import tempfile
import threading
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass

import pinocchio as pin

from ..errors import ModelError
from .urdf_check import UrdfSummary, parse_urdf_xml

__all__ = ["END_EFFECTOR_WORDS", "BuiltModel", "build_model", "end_effector_joints",
           "name_words"]

#: Whole words that mark a joint of a gripper or hand (see :func:`end_effector_joints`).
END_EFFECTOR_WORDS = frozenset({
    "finger", "fingers", "fingertip", "gripper", "hand", "palm", "thumb", "index", "middle",
    "ring", "pinky", "little", "knuckle", "jaw", "jaws", "claw",
})

_WORD = re.compile(r"[A-Z]?[a-z]+|[A-Z]+(?![a-z])|\d+")


def name_words(name: str) -> list[str]:
    """The words of a joint name, lower case: ``"LeftGripperYaw"`` -> left, gripper, yaw."""
    return [w.lower() for w in _WORD.findall(name)]


def _is_ee_name(name: str) -> bool:
    return any(w in END_EFFECTOR_WORDS for w in name_words(name))


def end_effector_joints(summary: UrdfSummary) -> list[str]:
    """Moving joints the lock rule takes for gripper or hand joints, in file order.

    A moving joint is one if its name holds a word of :data:`END_EFFECTOR_WORDS`, every
    moving joint below it does too (it heads an end-effector chain, it is not inside the arm),
    and some moving joint above it does not (the chain hangs on an arm)."""
    moving = [j for j in summary.joints.values() if j.type != "fixed"]

    def descendants(name: str) -> Iterable[str]:
        stack = summary.children_of(name)
        while stack:
            j = stack.pop()
            yield j
            stack.extend(summary.children_of(j))

    def ancestors(name: str) -> Iterable[str]:
        j = summary.parent_joint_of(name)
        while j is not None:
            yield j
            j = summary.parent_joint_of(j)

    chain = {
        j.name for j in moving
        if _is_ee_name(j.name)
        and all(_is_ee_name(d) for d in descendants(j.name) if summary.joints[d].type != "fixed")
    }
    return [
        j.name for j in moving
        if j.name in chain
        and any(summary.joints[a].type != "fixed" and a not in chain for a in ancestors(j.name))
    ]


@dataclass(frozen=True)
class BuiltModel:
    """The model to simulate and what the loader changed to get it.

    Attributes:
        model: The Pinocchio model, one coordinate per joint (``nq == nv``).
        locked: Joints locked out of the model, in Pinocchio's order.
        unbounded: Joints whose angle is unbounded (continuous, or limits [0, 0]).
        merged_links: ``{link: moving joint it is merged into}`` for links on fixed joints
            (``"world"`` for links fixed to the base).
        notices: One line per change (locked joints, unbounded joints).
    """

    model: pin.Model
    locked: tuple[str, ...]
    unbounded: tuple[str, ...]
    merged_links: dict[str, str]
    notices: tuple[str, ...]


def _unbounded_text(text: str, names: set[str]) -> str:
    """The URDF with the joints ``names`` as revolute/prismatic joints with limits [0, 0]
    (urdfdom wants limits; they are replaced by +-inf after the build)."""
    root = parse_urdf_xml(text, "URDF")[0]
    for joint in root.iter("joint"):
        if joint.get("name") not in names:
            continue
        if joint.get("type") == "continuous":
            joint.set("type", "revolute")
        limit = joint.find("limit")
        if limit is None:
            limit = ET.SubElement(joint, "limit", {"effort": "0", "velocity": "0"})
        limit.set("lower", "0")
        limit.set("upper", "0")
    return ET.tostring(root, encoding="unicode")


def _fixed_text(text: str, names: set[str]) -> str:
    """The URDF with the joints ``names`` made fixed (locked at q = 0)."""
    root = parse_urdf_xml(text, "URDF")[0]
    for joint in root.iter("joint"):
        if joint.get("name") in names:
            joint.set("type", "fixed")
    return ET.tostring(root, encoding="unicode")


def _build_unbounded(text: str, unbounded: set[str], source: object) -> pin.Model:
    """Build; the joints ``unbounded`` get limits [-inf, inf]."""
    model = _pinocchio_build(text, source)
    lower, upper = model.lowerPositionLimit.copy(), model.upperPositionLimit.copy()
    for name in unbounded:
        if model.existJointName(name):
            iq = model.joints[model.getJointId(name)].idx_q
            lower[iq], upper[iq] = -math.inf, math.inf
    model.lowerPositionLimit, model.upperPositionLimit = lower, upper
    return model


class _CapturedStderr:
    """Captures what C++ code writes on file descriptor 2 (urdfdom's ``Error:`` lines); one
    capture at a time in the process. Where fd 2 cannot be redirected (closed, no temporary
    file), nothing is captured and urdfdom's lines go where they go."""

    _lock = threading.Lock()

    def __enter__(self) -> _CapturedStderr:
        self.text, self._file, self._saved = "", None, None
        self._lock.acquire()
        try:
            sys.stderr.flush()
            self._file = tempfile.TemporaryFile(mode="w+b")
            self._saved = os.dup(2)
            os.dup2(self._file.fileno(), 2)
        except OSError:
            if self._saved is not None:
                os.close(self._saved)
            if self._file is not None:
                self._file.close()
            self._saved = None
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            if self._saved is not None:
                os.dup2(self._saved, 2)
                os.close(self._saved)
                self._file.seek(0)
                self.text = self._file.read().decode("utf-8", "replace")
                self._file.close()
        finally:
            self._lock.release()


def _pinocchio_build(text: str, source: object) -> pin.Model:
    """``pin.buildModelFromXML``; a failure or an ``Error:`` line of urdfdom is a ModelError
    with urdfdom's lines folded into its one-line message."""
    error: Exception | None = None
    with _CapturedStderr() as captured:
        try:
            model = pin.buildModelFromXML(text)
        except Exception as exc:  # Pinocchio raises bare RuntimeError/ValueError
            error = exc
    lines = [ln.strip() for ln in captured.text.splitlines()]
    errors = [ln.removeprefix("Error:").strip() for ln in lines if ln.startswith("Error:")]
    others = [ln for ln in lines if ln and not ln.startswith(("Error:", "at line"))]
    if others:  # not urdfdom's errors: pass them on
        sys.stderr.write("\n".join(others) + "\n")
    if error is not None or errors:
        said = "; ".join(errors) if errors else str(error)
        raise ModelError(f"Pinocchio cannot build a model: urdfdom: {said}", source=source)
    return model


def _mimic_locks(summary: UrdfSummary, locked: set[str], source: object,
                 keep: Iterable[str] = ()) -> set[str]:
    """Lock the followers of locked leaders, and the leader of locked followers (a gripper
    whose fingers mimic a ``drive_joint`` that has no gripper word in its name: the drive
    cannot move with its fingers locked), unless the leader is in ``keep``; refuse a mimic
    joint left in the model. Returns the leaders locked this way."""
    keep = set(keep)
    leaders: set[str] = set()
    changed = True
    while changed:
        changed = False
        for j in summary.joints.values():
            if j.type != "fixed" and j.mimic in locked and j.name not in locked:
                locked.add(j.name)
                changed = True
            leader = summary.joints.get(j.mimic) if j.mimic is not None else None
            if (j.name in locked and leader is not None and leader.type != "fixed"
                    and leader.name not in locked and leader.name not in keep):
                locked.add(leader.name)
                leaders.add(leader.name)
                changed = True
    for j in summary.joints.values():
        if j.type == "fixed" or j.mimic is None or j.name in locked:
            continue
        leader = j.mimic if j.mimic in summary.joints else f"{j.mimic} (not a joint of the file)"
        raise ModelError(
            f"is a <mimic> joint of '{leader}': cdm_arm gives every joint its own cable and "
            f"does not simulate coupled joints; lock it (lock=['{j.name}'], cdm-arm --lock "
            f"{j.name}) or remove the <mimic>",
            source=source,
            joint=j.name,
            value=j.mimic,
        )
    return leaders


def _check_names(names: Iterable[str], summary: UrdfSummary, what: str, source: object) -> None:
    moving = [j.name for j in summary.joints.values() if j.type != "fixed"]
    for name in names:
        if name not in moving:
            raise ModelError(
                f"cannot {what} '{name}': not a moving joint of the arm (moving joints: "
                f"{moving})",
                source=source,
                joint=name,
                value=name,
            )


def _merged_links(model: pin.Model) -> dict[str, str]:
    """Links Pinocchio merged into a moving body: BODY frames that are not the first body
    frame of their joint."""
    first: dict[int, str] = {}
    merged: dict[str, str] = {}
    for frame in model.frames:
        if frame.type != pin.FrameType.BODY:
            continue
        joint = int(frame.parentJoint)
        if joint in first or joint == 0:
            merged[frame.name] = "world" if joint == 0 else model.names[joint]
        else:
            first[joint] = frame.name
    return merged


def _listing(names: Iterable[str], limit: int = 8) -> str:
    names = list(names)
    shown = ", ".join(names[:limit])
    return shown + (f", ... ({len(names)} in all)" if len(names) > limit else "")


def build_model(
    text: str,
    summary: UrdfSummary,
    source: object,
    *,
    lock: Iterable[str] = (),
    keep: Iterable[str] = (),
) -> BuiltModel:
    """Build the model cdm_arm simulates from checked URDF text (see the module docstring).

    Args:
        text: The URDF text (already checked into ``summary``).
        summary: :func:`cdm_arm.model.urdf_check.check_urdf_text`'s result for ``text``.
        source: File or robot name, for messages.
        lock: Joints to lock besides the end-effector rule's.
        keep: Joints the end-effector rule would lock, to keep in the model.

    Raises:
        ModelError: a floating or multi-DOF joint, a mimic joint left in the model, an unknown
            name in ``lock``/``keep``, urdfdom errors, or no joint left.
    """
    lock, keep = list(lock), list(keep)
    _check_names(lock, summary, "lock", source)
    _check_names(keep, summary, "keep", source)
    both = sorted(set(lock) & set(keep))
    if both:
        raise ModelError(f"joint(s) {both} are both locked and kept", source=source, value=both)
    for j in summary.joints.values():
        if j.type in ("floating", "planar"):
            raise ModelError(
                f"floating-base or multi-DOF joint ({j.type}) is not supported: cdm_arm "
                "handles fixed-base arms with 1-DOF joints",
                source=source,
                joint=j.name,
                value=j.type,
            )
    by_rule = [j for j in end_effector_joints(summary) if j not in keep]
    locked_set = set(by_rule) | set(lock)
    leaders = _mimic_locks(summary, locked_set, source, keep)

    continuous = [j.name for j in summary.joints.values() if j.type == "continuous"]
    zero_limits = [j.name for j in summary.joints.values() if j.limits == (0.0, 0.0)]
    unbounded = set(continuous) | set(zero_limits)
    built_text = _unbounded_text(text, unbounded) if unbounded else text
    model = _build_unbounded(built_text, unbounded, source)
    for jid in range(1, model.njoints):
        joint = model.joints[jid]
        if joint.nq != 1 or joint.nv != 1:  # pragma: no cover - the XML check refuses these
            raise ModelError(f"joint model {joint.shortname()} is not a 1-DOF joint",
                             source=source, joint=model.names[jid], value=joint.shortname())
    locked = tuple(n for n in model.names[1:] if n in locked_set)  # Pinocchio's order
    if locked:
        # A locked joint at 0 is a fixed joint: built so, Pinocchio merges its links into the
        # moving body they hang on, as it does for the file's fixed joints (same model as
        # pin.buildReducedModel at the neutral pose, and its frames list every merged link).
        model = _build_unbounded(_fixed_text(built_text, set(locked)), unbounded, source)
    if model.nv == 0:
        raise ModelError("the arm has no actuated joint", source=source)
    merged = _merged_links(model)  # on the final model: names only joints that stay

    notices = []
    if locked:
        rule = [j for j in locked if j in by_rule]
        drive = [j for j in locked if j in leaders and j not in by_rule]
        extra = [j for j in locked if j not in by_rule and j not in leaders]
        parts = []
        if rule:
            parts.append(f"{_listing(rule)} (end-effector rule; keep=[...] or --keep to "
                         "simulate them)")
        if drive:
            parts.append(f"{_listing(drive)} (leader of locked <mimic> joints: the drive of "
                         "a locked gripper)")
        if extra:
            parts.append(f"{_listing(extra)} (asked for, or mimic followers of locked joints)")
        notices.append("locked at 0: " + "; ".join(parts))
    continuous = [j for j in continuous if j not in locked_set]  # name only joints that stay
    zero_limits = [j for j in zero_limits if j not in locked_set]
    if continuous:
        notices.append(f"continuous joint(s) {_listing(continuous)} simulated as revolute "
                       "joints with unbounded angle")
    if zero_limits:
        notices.append(f"joint(s) {_listing(zero_limits)} have limits [0, 0] (or none given): "
                       "taken as no limits")
    return BuiltModel(model, locked, tuple(sorted(unbounded - locked_set)), merged,
                      tuple(notices))
