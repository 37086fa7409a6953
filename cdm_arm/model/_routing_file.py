"""Parsing of a routing file's tables into :class:`~.routing.CableRouting`'s arrays: every
key, joint, motor and field checked by name (the values themselves are checked by the
dataclass)."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from ..errors import ModelError, did_you_mean

__all__ = ["parse_routing", "CABLE_FIELDS", "MOTOR_FIELDS", "FRICTION_FIELDS"]

#: Cable field -> (unit, required?)
CABLE_FIELDS: dict[str, tuple[str, bool]] = {
    "motor": ("motor name", True), "motor_radius": ("m", True), "routing": ("m", True),
    "stiffness": ("N/m", True), "damping": ("N·s/m", True), "kind": ("open|closed", True),
    "pretension": ("N", False), "tension_min": ("N", False), "tension_max": ("N", False),
    "tension_offset": ("N", False),
}
#: Motor field -> unit (both required).
MOTOR_FIELDS: dict[str, str] = {"inertia": "kg·m²", "damping": "N·m·s/rad"}
#: Link friction field -> (unit, default).
FRICTION_FIELDS: dict[str, tuple[str, float]] = {
    "viscous_friction": ("N·m·s/rad", 0.0), "coulomb_friction": ("N·m", 0.0),
    "coulomb_velocity": ("rad/s", 0.01),
}

TOP_KEYS = ("description", "joints", "motors", "cables")


def _table(value: object, where: str, source: str) -> Mapping[str, object]:
    if not isinstance(value, Mapping):
        raise ModelError(f"expected a table, got {type(value).__name__} {value!r}",
                         source=source, field=where, value=value)
    return value


def _number(value: object, where: str, source: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ModelError(f"expected a number, got {type(value).__name__} {value!r}",
                         source=source, field=where, value=value)
    return float(value)


def _known(table: Mapping[str, object], allowed: tuple[str, ...] | list[str], where: str,
           source: str) -> None:
    for key in table:
        if key not in allowed:
            raise ModelError(f"unknown key '{key}'{did_you_mean(key, allowed)}; allowed: "
                             f"{list(allowed)}", source=source, field=f"{where}{key}",
                             value=key)


def parse_routing(data: Mapping[str, object], joint_names: tuple[str, ...],
                  source: str) -> dict[str, object]:
    """The keyword arguments of :class:`CableRouting` from a parsed routing file."""
    _known(data, TOP_KEYS, "", source)
    for key in ("motors", "cables"):
        if key not in data:
            raise ModelError(f"missing the [{key}.<name>] tables", source=source, field=key)
    motors = _table(data["motors"], "motors", source)
    cables = _table(data["cables"], "cables", source)
    joints = _table(data.get("joints", {}), "joints", source)
    if not motors or not cables:
        raise ModelError("needs at least one motor and one cable", source=source,
                         field="motors" if not motors else "cables")
    n = len(joint_names)
    friction = {name: np.full(n, default) for name, (_u, default) in FRICTION_FIELDS.items()}
    for jname, entry in joints.items():
        if jname not in joint_names:
            raise ModelError(f"unknown joint{did_you_mean(jname, joint_names)}; the arm's "
                             f"joints are {list(joint_names)}", source=source,
                             field=f"joints.{jname}", value=jname)
        entry = _table(entry, f"joints.{jname}", source)
        _known(entry, list(FRICTION_FIELDS), f"joints.{jname}.", source)
        for name, v in entry.items():
            friction[name][joint_names.index(jname)] = _number(v, f"joints.{jname}.{name}",
                                                               source)
    motor_names = tuple(motors)
    inertia, damping = [], []
    for mname, entry in motors.items():
        entry = _table(entry, f"motors.{mname}", source)
        _known(entry, list(MOTOR_FIELDS), f"motors.{mname}.", source)
        for name in MOTOR_FIELDS:
            if name not in entry:
                raise ModelError("missing field", source=source, field=f"motors.{mname}.{name}")
        inertia.append(_number(entry["inertia"], f"motors.{mname}.inertia", source))
        damping.append(_number(entry["damping"], f"motors.{mname}.damping", source))
    cable_names = tuple(cables)
    c, m = len(cable_names), len(motor_names)
    R, B = np.zeros((c, n)), np.zeros((c, m))
    cols: dict[str, list[float]] = {k: [] for k in ("stiffness", "damping", "pretension",
                                                    "tension_min", "tension_max",
                                                    "tension_offset")}
    is_open = []
    for j, cname in enumerate(cable_names):
        where = f"cables.{cname}"
        entry = _table(cables[cname], where, source)
        _known(entry, list(CABLE_FIELDS), f"{where}.", source)
        for name, (_unit, required) in CABLE_FIELDS.items():
            if required and name not in entry:
                raise ModelError("missing field", source=source, field=f"{where}.{name}")
        motor = entry["motor"]
        if motor not in motor_names:
            raise ModelError(f"names unknown motor {motor!r}{did_you_mean(motor, motor_names)};"
                             f" the motors are {list(motor_names)}", source=source,
                             field=f"{where}.motor", value=motor)
        B[j, motor_names.index(motor)] = _number(entry["motor_radius"], f"{where}.motor_radius",
                                                 source)
        row = _table(entry["routing"], f"{where}.routing", source)
        for jname, r in row.items():
            if jname not in joint_names:
                raise ModelError(f"routes over unknown joint {jname!r}"
                                 f"{did_you_mean(jname, joint_names)}; the arm's joints are "
                                 f"{list(joint_names)}", source=source,
                                 field=f"{where}.routing.{jname}", value=jname)
            v = _number(r, f"{where}.routing.{jname}", source)
            if not math.isfinite(v):
                raise ModelError(f"radius {v!r} is not finite [m]", source=source,
                                 field=f"{where}.routing.{jname}", value=v)
            R[j, joint_names.index(jname)] = v
        kind = entry["kind"]
        if kind not in ("open", "closed"):
            raise ModelError(f"expected 'open' or 'closed', got {kind!r}", source=source,
                             field=f"{where}.kind", value=kind)
        is_open.append(kind == "open")
        lo_default = 0.0 if kind == "open" else -math.inf
        for name, default in (("stiffness", None), ("damping", None), ("pretension", None),
                              ("tension_min", lo_default), ("tension_max", math.inf),
                              ("tension_offset", 0.0)):
            if name == "pretension" and name not in entry:
                default = max(lo_default, 0.0) if kind == "open" else 0.0
            v = entry.get(name, default)
            cols[name].append(_number(v, f"{where}.{name}", source))
    return dict(joint_names=joint_names, motor_names=motor_names, cable_names=cable_names,
                routing=R, motor_map=B, open=np.array(is_open), motor_inertia=inertia,
                motor_damping=damping, source=source, **cols, **friction)
