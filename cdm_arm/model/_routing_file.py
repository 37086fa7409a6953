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


#: The meaning of each field, for the generated docs/scenario.md (:func:`routing_doc_lines`).
FIELD_DOC: dict[str, str] = {
    "motor": "The motor the cable is wound on (a `[motors.<name>]` table).",
    "motor_radius": "b, the motor pulley radius (> 0): the cable's row of B holds it.",
    "routing": "The cable's row of R: `{joint = radius}`, signed pulley radii; a positive "
               "radius pulls that joint positive. Joints left out are 0.",
    "stiffness": "k, cable stiffness (> 0).",
    "damping": "d, cable damping (>= 0).",
    "kind": "`\"open\"` (tension only: t = max(0, k δ + d δ̇ + t_0), slack below) or "
            "`\"closed\"` (bilateral, today's model).",
    "pretension": "The tension the distribution aims at, within the bounds (default: "
                  "tension_min on open cables, 0 on closed): it takes the tensions nearest "
                  "the pretensions that make τ, so choose them with the load in mind (the "
                  "gravity hold of `TensionDistribution(arm.routing)(arm.gravity(q))` well "
                  "above every tension_min: a cable commanded at its bound dips below it as "
                  "the tension lags the command).",
    "tension_min": "Lower tension bound (open: >= 0, default 0; closed: default -inf).",
    "tension_max": "Upper tension bound, > tension_min (default inf).",
    "tension_offset": "t_0, the tension at zero stretch δ = B θ − R q (default 0).",
    "inertia": "J of the motor rotor (> 0).",
    "motor_damping": "d_m of the motor (>= 0).",
}


def routing_doc_lines() -> list[str]:
    """The "Cable routing files" section of docs/scenario.md (markdown lines)."""
    out = [
        "", "## Cable routing files", "",
        "A transmission described by its routing (issue 26; [cables.md](cables.md)): "
        "`[motors.<name>]` tables (`inertia` [kg·m²], `damping` [N·m·s/rad], both required), "
        "`[cables.<name>]` tables (below) and optional `[joints.<joint>]` tables of link "
        "friction (`viscous_friction`, `coulomb_friction`, `coulomb_velocity`; default 0, 0, "
        "0.01). A transmission file with `[cables]` tables is read as one, as the URDF's "
        "sidecar (named `<urdf stem>.transmission.toml` whatever it holds: a "
        "`<stem>.cables.toml` beside the URDF is not looked for) or by the `transmission` "
        "key. Stretch δ = B θ − R q, tension t = k δ + d δ̇ "
        "+ t_0 (open cables: max(0, ·)), joint torque Rᵀ t, motor load Bᵀ t. A routing that "
        "cannot make every joint torque with positive tensions on its open cables (rank R < "
        "n, or no null vector of Rᵀ positive on them) is refused with the reason; so is a "
        "group of cables the tension distribution cannot handle (more than n+1 on n joints). "
        "Runs go through the compiled cable loop `simulate_cables_fast` (the default "
        "engine; `simulate_cables`, the Python loop, with `--engine reference`); `[integrator]` "
        "applies (`rtol`, `atol`, `method`, default `\"rodas4\"` here; `substeps` and "
        "`jacobian_reuse` are refused: the plant locates every kink with an exact Jacobian "
        "each sub-step); `[faults]` apply (`torque_limit` bounds the joint-torque command "
        "before the tension distribution, `stiffness_drop` scales every cable's k). The "
        "per-joint loops refuse a routed arm, except one closed cable per joint with R = B = "
        "I, which is today's transmission and runs today's plant. Examples: "
        "`urdf/cable_arm_2dof_2n.cables.toml`, `urdf/cable_arm_2dof_n1.cables.toml`, "
        "`urdf/cable_arm_3dof_n1.transmission.toml`.",
        "", "| cable field | unit | required | meaning |", "|---|---|---|---|",
    ]
    for name, (unit, required) in CABLE_FIELDS.items():
        out.append(f"| `{name}` | {unit} | {'yes' if required else 'no'} | "
                   f"{FIELD_DOC[name].replace('|', '&#124;')} |")
    return out
