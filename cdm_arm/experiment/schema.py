"""The schema of scenario files: the tables and their keys with the type each expects
(``_TOP``, ``_TRAJ``, ``_ENV``, ...), the checks that name the file and the key path of a
bad value (:func:`_check_table`, units, kinds, gain types, the ``[tde]`` table, labels).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import fields
from pathlib import Path
from typing import Any

from ..control import CONTROLLERS
from ..errors import ScenarioError, did_you_mean
from ..names import TEXT_MAX, BadName, check_text, plain_name, shorten

NUMBER = "number"


NUMBERS = "number or list of numbers"


STRING = "string"


TABLE = "table"


BOOLEAN = "boolean"


def _type_ok(value: object, kind: str) -> bool:
    is_num = isinstance(value, int | float) and not isinstance(value, bool)
    if kind == NUMBER:
        return is_num
    if kind == NUMBERS:
        return is_num or (isinstance(value, list) and len(value) > 0 and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value))
    if kind == STRING:
        return isinstance(value, str)
    if kind == TABLE:
        return isinstance(value, dict)
    if kind == BOOLEAN:
        return isinstance(value, bool)
    raise AssertionError(kind)


def _check_table(table: Mapping[str, Any], schema: dict[str, tuple[str, bool]], path: str,
                 source: object) -> None:
    """Every key known, every required key present, every value of its type; numbers finite."""
    for key in table:
        if key not in schema:
            raise ScenarioError(f"unknown key{did_you_mean(key, schema)}; allowed here: "
                                f"{sorted(schema)}", source=source, key=f"{path}{key}",
                                value=key)
    for key, (kind, required) in schema.items():
        if key not in table:
            if required:
                raise ScenarioError("missing required field", source=source, key=f"{path}{key}")
            continue
        value = table[key]
        if not _type_ok(value, kind):
            raise ScenarioError(f"expected a {kind}, got {type(value).__name__} {value!r}",
                                source=source, key=f"{path}{key}", value=value)
        if kind in (NUMBER, NUMBERS):
            vals = value if isinstance(value, list) else [value]
            if any(isinstance(v, float) and math.isnan(v) for v in vals):
                raise ScenarioError(f"NaN is not a valid value: {value!r}", source=source,
                                    key=f"{path}{key}", value=value)


_TOP = {
    "name": (STRING, True), "description": (STRING, False), "arm": (STRING, True),
    "transmission": (STRING, False), "duration": (NUMBER, True),
    "control_period": (NUMBER, False), "convergence_threshold": (NUMBER, False),
    "q0": (NUMBERS, False), "trajectory": (TABLE, True), "envelope": (TABLE, False),
    "disturbance": (TABLE, False), "controllers": (TABLE, False), "faults": (TABLE, False),
    "record_every": (NUMBER, False),
    "report": (TABLE, False), "integrator": (TABLE, False), "tde": (TABLE, False),
    "inertia": (TABLE, False),
}


#: ``[tde]``: the one estimator every TDE-based controller uses (keys of
#: :data:`cdm_arm.control.tde.TDE_KEYS`).
_TDE = {"delay_steps": (NUMBER, False), "averaged": (BOOLEAN, False),
        "filter_hz": (NUMBER, False), "startup": (NUMBER, False)}


_INERTIA = {"repair": (NUMBER, False), "from_geometry": (BOOLEAN, False),
            "density": (NUMBER, False)}
_INTEGRATOR = {"method": (STRING, False), "rtol": (NUMBER, False), "atol": (NUMBER, False),
               "substeps": (NUMBER, False), "jacobian_reuse": (NUMBER, False)}


_REPORT = {"paper_claims": (BOOLEAN, False)}


_FAULTS = {
    "noise_std": (NUMBERS, False), "seed": (NUMBER, False), "torque_limit": (NUMBERS, False),
    "payload_change": (NUMBERS, False), "stiffness_drop": (NUMBERS, False),
    "dropped_samples": (NUMBERS, False), "delayed_samples": (NUMBERS, False),
}


_TRAJ = {"units": (STRING, False), "t0": (NUMBER, False), "t1": (NUMBER, True),
         "q0": (NUMBERS, True), "q1": (NUMBERS, True), "v0": (NUMBERS, False),
         "a0": (NUMBERS, False)}


_ENV = {"units": (STRING, False), "low": (TABLE, True), "high": (TABLE, True)}


_BOUND = {
    "exponential": {"kind": (STRING, True), "a": (NUMBERS, True), "b": (NUMBERS, True),
                    "c": (NUMBERS, True)},
    "constant": {"kind": (STRING, True), "value": (NUMBERS, True)},
    "none": {"kind": (STRING, True)},
}


_DIST = {
    "cosine": {"kind": (STRING, True), "amplitude": (NUMBERS, True), "omega": (NUMBERS, True),
               "phase": (NUMBERS, False), "offset": (NUMBERS, False)},
    "none": {"kind": (STRING, True)},
}


_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}


def _units(table: Mapping[str, Any], path: str, source: object) -> float:
    units = table.get("units", "rad")
    if units not in _UNITS:
        raise ScenarioError(f"units must be one of {sorted(_UNITS)}, got {units!r}",
                            source=source, key=f"{path}units", value=units)
    return _UNITS[units]


def _kind(table: Mapping[str, Any], kinds: Mapping[str, Any], path: str, source: object) -> str:
    kind = table.get("kind")
    if kind not in kinds:
        raise ScenarioError(f"kind must be one of {sorted(kinds)}, got {kind!r}", source=source,
                            key=f"{path}kind", value=kind)
    _check_table(table, kinds[kind], path, source)
    return kind


def _check_gain_types(name: str, gains: Mapping[str, Any], kind: str, source: object) -> None:
    """Booleans only for boolean gains (``k3 = true`` is not 1.0)."""

    bool_fields = {f.name for f in fields(CONTROLLERS[kind].gains_class)
                   if f.type in ("bool", bool) or isinstance(f.default, bool)}
    for key, value in gains.items():
        if key == "type" or key in bool_fields:
            continue
        if isinstance(value, bool) or (isinstance(value, list)
                                       and any(isinstance(v, bool) for v in value)):
            raise ScenarioError(f"expected a number, got boolean {str(value).lower()}",
                                source=source, key=f"controllers.{name}.{key}", value=value)


def _check_names(data: dict[str, Any], source: Path | None) -> None:
    """The scenario's name and description are text (:func:`cdm_arm.names.check_text`);
    its controller labels are plain names (they name the folders of a compare)."""
    for key, kw in (("name", {}), ("description", {"limit": TEXT_MAX, "multiline": True,
                                                    "empty": True})):
        if key in data:
            try:
                check_text(data[key], key, **kw)
            except BadName as exc:
                raise ScenarioError(str(exc), source=source, key=key,
                                    value=shorten(data[key])) from None
    for name in data.get("controllers", {}) if isinstance(data.get("controllers"), dict) else ():
        try:
            plain_name(name, "label")
        except BadName as exc:
            raise ScenarioError(f"{exc}: compare names a folder after it", source=source,
                                key=f"controllers.{name}", value=shorten(name)
                                ) from None


def _check_tde(table: Mapping[str, Any], duration: float, dt: float, source: object) -> None:
    """``[tde]``: L an integer >= 1 shorter than the run, the low-pass cut-off in (0, Nyquist),
    the start-up window in [(L + 1) Δt, duration)."""
    L = table.get("delay_steps", 1)
    if isinstance(L, bool) or not isinstance(L, int) or L < 1:
        raise ScenarioError(f"expected an integer >= 1 (the TDE delay in control periods), "
                            f"got {L!r}", source=source, key="tde.delay_steps", value=L)
    if L * dt >= duration:
        raise ScenarioError(f"TDE delay of {L} control periods is not shorter than the run "
                            f"({duration:g} s)", source=source, key="tde.delay_steps", value=L)
    fc = table.get("filter_hz")
    if fc is not None and not (math.isfinite(fc) and 0 < fc < 0.5 / dt):
        raise ScenarioError(f"expected a cut-off in (0, {0.5 / dt:g}) Hz (below the Nyquist "
                            f"frequency of the control period), got {fc!r}", source=source,
                            key="tde.filter_hz", value=fc)
    ts = table.get("startup")
    if ts is not None and not (math.isfinite(ts) and (L + 1) * dt * (1 - 1e-12) <= ts
                               < duration):
        raise ScenarioError(f"expected a start-up window in [{(L + 1) * dt:g}, {duration:g}) "
                            f"s ((L + 1) control periods at least, shorter than the run), got "
                            f"{ts!r}", source=source, key="tde.startup", value=ts)


def _largest(value: object) -> float | None:
    """The largest of one number or a list of numbers (``None`` for anything else: the
    gains dataclass reports it)."""
    values = value if isinstance(value, list) else [value]
    if not values or not all(isinstance(v, int | float) and not isinstance(v, bool)
                             for v in values):
        return None
    return float(max(values))
