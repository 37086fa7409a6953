"""What a ``cdm-arm tune`` page can change, checked, and written back as a scenario file.

:class:`TuneSettings` holds the scenario's tables (``Scenario.data``, paths made absolute and
automatic gains pinned to the values :mod:`cdm_arm.control.tuning` chose) and the knobs of the page
(:class:`Knob`): every gain of each controller's gains dataclass (one knob per joint for a
per-joint gain), the envelope parameters, the disturbance amplitude and frequency, the
payload. :meth:`TuneSettings.set` checks a new value by building the scenario's pieces with it
(our :class:`~cdm_arm.errors.ScenarioError` for a bad one, naming the key) before it is kept.
:meth:`TuneSettings.toml` writes the current settings as a scenario file ``cdm-arm run``
accepts, with a comment that lists what changed.
"""

from __future__ import annotations

import copy
import json
import math
import os
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from cdm_arm.control import controller_class, is_path_spec
from cdm_arm.control.tuning import TUNABLE, is_auto
from cdm_arm.errors import CdmArmError, one_line
from cdm_arm.experiment.scenario import Scenario, scenario_from_mapping

__all__ = ["Knob", "TuneSettings", "TuneError", "dump_toml"]

#: Half a decade each side: the range shown for a gain without a stability analysis.
HALF_DECADE = math.sqrt(10.0)

#: What an optional gain left unset (``tde_startup``, ``tde_filter_hz``: the law's default)
#: shows in its field; typing it (or nothing) clears the gain again.
UNSET = "unset"


class TuneError(CdmArmError, ValueError):
    """A value the tune page refuses (not a number, NaN, a gain out of its domain, ...)."""


@dataclass(frozen=True)
class Knob:
    """One field of the page.

    Attributes:
        key: Path of the value in the scenario's tables, e.g. ``("controllers", "tdc", "Kp")``.
        index: Joint index into a per-joint list (``None``: the whole value).
        label: Field label. kind: ``"number"``, ``"bool"``, ``"vector"`` (comma-separated
            numbers) or ``"optional"`` (a number, 0 meaning unset).
        hint: The range of the value (stable window of M̄, else half a decade either side).
        group: Controller label, or ``""`` for a scenario knob (re-runs every controller).
    """

    key: tuple[str, ...]
    index: int | None
    label: str
    kind: str
    hint: str
    group: str

    @property
    def name(self) -> str:
        """Dotted key, with the joint index: ``controllers.tdc.M_bar[1]``."""
        return ".".join(self.key) + ("" if self.index is None else f"[{self.index}]")


def _fmt(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


class TuneSettings:
    """The tables of one page and its knobs.

    Args:
        scenario: The scenario as loaded (validated).
        labels: Controller labels of the page (each a registered controller or a variant).
    """

    def __init__(self, scenario: Scenario, labels: list[str]) -> None:
        self.source = scenario.source
        self.labels = list(labels)
        self.arm = scenario.build_arm()
        self.n = self.arm.n_joints
        data = copy.deepcopy(scenario.data)
        data["arm"] = scenario.arm
        if scenario.transmission is not None:
            data["transmission"] = scenario.transmission
        table = data.setdefault("controllers", {})
        self.pinned: dict[str, list[str]] = {}
        self.kinds: dict[str, str] = {}
        self.windows: dict[str, list[dict[str, Any]] | None] = {}
        #: The critical k1 of the adaptive laws (``None``: not one of them).
        self.k1_ceiling: dict[str, float | None] = {}
        for label in self.labels:
            gains = table.setdefault(label, {})
            kind = gains.get("type", label)
            self.kinds[label] = kind
            tuning = scenario.tuning(label)
            if tuning is not None:  # pin what "auto" chose: the saved file needs no tuning
                auto = [k for k in TUNABLE.get(kind, ()) if k not in gains or is_auto(gains[k])]
                for k in auto:
                    gains[k] = tuning.gains[k]
                self.pinned[label] = auto
            if kind in TUNABLE:
                self.windows[label] = scenario.check_gains(label)[0].describe()["joints"]
                self.k1_ceiling[label] = k1_ceiling_of(scenario, label)
        self.data = data
        self.original = copy.deepcopy(data)
        self.check(data)

    # ------------------------------------------------------------------ reading
    def get(self, key: tuple[str, ...], data: dict[str, Any] | None = None) -> Any:
        node: Any = self.data if data is None else data
        for k in key:
            if not isinstance(node, dict) or k not in node:
                return None
            node = node[k]
        return node

    def gains(self, label: str) -> dict[str, Any]:
        """Every gain of ``label``: the table's, else the gains dataclass's default."""
        cls = controller_class(self.kinds[label]).gains_class
        defaults = cls().as_dict() if cls is not None else {}
        table = {k: v for k, v in self.data["controllers"][label].items() if k != "type"}
        return defaults | table

    def value(self, knob: Knob) -> Any:
        """The knob's current value as the page shows it."""
        if knob.group:
            v = self.gains(knob.group).get(knob.key[-1])
        else:
            v = self.get(knob.key)
        if knob.key[0] == "faults":  # payload_change = [t, mass]
            return 0.0 if v is None else float(v[1])
        if knob.kind == "optional":  # shown as typed: "unset", or its number
            return UNSET if v is None else f"{float(v):g}"
        if v is None and knob.kind == "number":
            return 0.0
        if knob.index is not None:
            return float(v[knob.index])
        if knob.kind == "vector":
            return ", ".join(f"{float(x):g}" for x in np.ravel(v))
        return v

    # ------------------------------------------------------------------ knobs
    def controller_knobs(self, label: str) -> list[Knob]:
        """A knob per gain of ``label``'s gains dataclass (per joint for a per-joint gain)."""
        cls = controller_class(self.kinds[label]).gains_class
        if cls is None:
            return []
        gains = self.gains(label)
        windows = self.windows.get(label)
        out = []
        for f in fields(cls):
            key = ("controllers", label, f.name)
            v = gains.get(f.name)
            if isinstance(f.default, bool):
                out.append(Knob(key, None, f.name, "bool", "on / off", label))
                continue
            if v is None:
                out.append(Knob(key, None, f.name, "optional", "unset (the default); type a "
                                "number to set it, 'unset' to clear it", label))
                continue
            vals = np.ravel(np.asarray(v, dtype=float))
            per_joint = isinstance(v, list) and len(vals) == self.n
            for i in range(self.n) if per_joint else [None]:
                x = float(vals[0 if i is None else i])
                if f.name == "M_bar" and windows is not None:
                    hint = "stable window of M̄ (cdm_arm.control.tuning): " + "; ".join(
                        f"{w['joint']} {_window(w)}" for w in (
                            windows if i is None else [windows[i]]))
                else:
                    hint = (f"range: [{x / HALF_DECADE:.3g}, {x * HALF_DECADE:.3g}] (a decade "
                            "around the value)" if x else "range: any")
                name = f.name if i is None else f"{f.name} · {self.arm.joint_names[i]}"
                out.append(Knob(key, i, name, "number", hint, label))
        return out

    def scenario_knobs(self) -> list[Knob]:
        """The envelope parameters, the disturbance amplitude and frequency, the payload."""
        out: list[Knob] = []
        env = self.data.get("envelope")
        if env is not None:
            unit = env.get("units", "rad")
            names = {"exponential": (("a", unit), ("b", "1/s"), ("c", unit)),
                     "constant": (("value", unit),)}
            for side, sym in (("low", "Ω_L"), ("high", "Ω_H")):
                for k, u in names.get(env[side]["kind"], ()):
                    out.append(self._num_or_vector(("envelope", side, k), f"{sym} {k} [{u}]"))
        dist = self.data.get("disturbance")
        if dist is None or dist.get("kind") == "none":
            self.data["disturbance"] = dist = {"kind": "cosine", "amplitude": 0.0,
                                               "omega": 0.0}
            self.original["disturbance"] = copy.deepcopy(dist)
        out.append(self._num_or_vector(("disturbance", "amplitude"), "τ_d amplitude [N·m]"))
        out.append(self._num_or_vector(("disturbance", "omega"), "τ_d frequency ω [rad/s]"))
        pc = self.get(("faults", "payload_change"))
        at = 0.0 if pc is None else float(pc[0])
        out.append(Knob(("faults", "payload_change"), None,
                        f"payload [kg] from t = {at:g} s", "number",
                        "a point mass at the end effector (faults.payload_change)", ""))
        return out

    def _num_or_vector(self, key: tuple[str, ...], label: str) -> Knob:
        v = self.get(key)
        kind = "vector" if isinstance(v, list) else "number"
        x = float(np.ravel(v)[0]) if v is not None else 0.0
        hint = ("comma-separated, one per joint, or one for all" if kind == "vector" else
                f"range: [{x / HALF_DECADE:.3g}, {x * HALF_DECADE:.3g}]" if x else "range: any")
        return Knob(key, None, label, kind, hint, "")

    # ------------------------------------------------------------------ writing
    def set(self, knob: Knob, raw: Any) -> list[str]:
        """Check and keep ``raw`` for ``knob``; the labels whose run is now stale.

        Raises:
            TuneError: not a number, NaN or infinite, or a value the scenario refuses
                (the message names the key); the settings are unchanged then.
        """
        value = self._parse(knob, raw)
        data = copy.deepcopy(self.data)
        node = data
        for k in knob.key[:-1]:
            node = node.setdefault(k, {})
        leaf = knob.key[-1]
        if knob.key[0] == "faults":
            if value < 0:
                raise TuneError(f"{knob.name}: payload mass must be >= 0 [kg], got {value:g}")
            at = 0.0 if node.get(leaf) is None else float(node[leaf][0])
            if value == 0.0 and self.get(knob.key, self.original) is None:
                node.pop(leaf, None)
            else:
                node[leaf] = [at, value]
        elif knob.index is not None:
            current = list(node.get(leaf, self.gains(knob.group)[leaf]))
            current[knob.index] = value
            node[leaf] = current
        elif knob.kind == "optional" and value == 0.0:
            node.pop(leaf, None)
        else:
            node[leaf] = value
        try:
            self.check(data)
        except CdmArmError as exc:
            raise TuneError(str(exc).splitlines()[0]) from None
        self.data = data
        return [knob.group] if knob.group else list(self.labels)

    def _parse(self, knob: Knob, raw: Any) -> Any:
        if knob.kind == "optional" and isinstance(raw, str):
            text = raw.strip().lower()
            if text in ("", UNSET, "none", "auto"):
                return 0.0  # unset (popped from the table below)
            try:
                raw = float(text)
            except ValueError:
                raise TuneError(f"{knob.name}: expected a number or 'unset', got {raw!r}"
                                ) from None
        if knob.kind == "bool":
            if not isinstance(raw, bool):
                raise TuneError(f"{knob.name}: expected true or false, got {raw!r}")
            return raw
        if knob.kind == "vector":
            try:
                vals = [float(s) for s in str(raw).replace(";", ",").split(",") if s.strip()]
            except ValueError:
                raise TuneError(f"{knob.name}: expected numbers separated by commas, got "
                                f"{str(raw)!r}") from None
            if not vals:
                raise TuneError(f"{knob.name}: expected at least one number, got {raw!r}")
            bad = [x for x in vals if not math.isfinite(x)]
            if bad:
                raise TuneError(f"{knob.name}: {bad[0]} is not a valid value (finite "
                                f"numbers only), got {str(raw)!r}")
            if len(vals) not in (1, self.n):
                raise TuneError(f"{knob.name}: {len(vals)} values, the arm has {self.n} "
                                "joints (give one per joint, or one for all)")
            return vals[0] if len(vals) == 1 else vals
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise TuneError(f"{knob.name}: expected a number, got {raw!r}")
        if not math.isfinite(raw):
            raise TuneError(f"{knob.name}: {raw} is not a valid value (finite numbers only)")
        if knob.key[-1] == "tde_delay_steps":  # the one integer gain
            if not float(raw).is_integer():
                raise TuneError(f"{knob.name}: expected an integer, got {raw}")
            return int(raw)
        return float(raw)

    def check(self, data: dict[str, Any]) -> Scenario:
        """The scenario of ``data`` with its pieces built (our errors for a bad value)."""
        scenario = scenario_from_mapping(copy.deepcopy(data))
        scenario._arm_cache.append(self.arm)  # noqa: SLF001 - the scenario's own cache
        n = self.n
        scenario.build_envelope(n)
        scenario.build_disturbance(n)
        scenario.build_faults()
        for label in self.labels:
            scenario.build_controller(label, n)
        return scenario

    def changes(self) -> list[str]:
        """One line per value that differs from the file as loaded."""
        out: list[str] = []

        def walk(a: Any, b: Any, path: str) -> None:
            if isinstance(a, dict) or isinstance(b, dict):
                a, b = a if isinstance(a, dict) else {}, b if isinstance(b, dict) else {}
                for k in list(a) + [k for k in b if k not in a]:
                    walk(a.get(k), b.get(k), f"{path}.{k}" if path else k)
            elif (isinstance(a, list) and isinstance(b, list) and len(a) == len(b) == self.n
                  and path.startswith("controllers.")):
                for i, (x, y) in enumerate(zip(a, b, strict=True)):
                    if x != y:
                        out.append(f"{path}[{self.arm.joint_names[i]}]: {_fmt(x)} -> "
                                   f"{_fmt(y)}")
            elif a != b:
                out.append(f"{path}: {_fmt(a) if a is not None else '(unset)'} -> "
                           f"{_fmt(b) if b is not None else '(unset)'}")

        walk(self.original, self.data, "")
        return out

    def toml(self, path: str | Path) -> str:
        """The current settings as a scenario file to be written at ``path`` (paths in it
        relative to that folder)."""
        where = Path(path).resolve().parent
        data = copy.deepcopy(self.data)

        def rel(p: str) -> str:
            return os.path.relpath(p, where) if os.path.isabs(p) else p

        if data["arm"].endswith((".urdf", ".xml")) or os.path.isabs(data["arm"]):
            data["arm"] = rel(data["arm"])
        if "transmission" in data:
            data["transmission"] = rel(data["transmission"])
        for gains in data.get("controllers", {}).values():
            t = gains.get("type")
            if isinstance(t, str) and is_path_spec(t):
                file, _, cls = t.rpartition(":")
                gains["type"] = f"{rel(file)}:{cls}"
        stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        head = [f"# Saved by `cdm-arm tune` from {self.source or 'a scenario'} ({stamp}).",
                "# What changed from that file:"]
        head += [f"#   {line}" for line in self.changes()] or ["#   nothing"]
        for label, auto in self.pinned.items():
            if auto:
                head.append(f"# Automatic gains pinned for {label} (as cdm_arm.control.tuning "
                            f"chose them): {', '.join(auto)}")
        # Comment lines stay comments: a newline in a path or a value cannot start a key.
        head = [f"#{one_line(h[1:], 2000)}" for h in head]
        return "\n".join(head) + "\n\n" + dump_toml(data)

    def save(self, path: str | Path, overwrite: bool = False) -> Path:
        """Write :meth:`toml` to ``path`` (a ``.toml`` file; atomically).

        Never the scenario this page was opened on (its comments would be lost), never a
        symlink, and an existing file only with ``overwrite`` (the page's explicit
        confirmation)."""
        from cdm_arm.atomic import atomic_write

        p = Path(str(path).strip()).expanduser()
        if p.suffix != ".toml":
            raise TuneError(f"save: {p}: the file name should end in .toml")
        if p.is_symlink():
            raise TuneError(f"save: {p}: is a symlink; refusing to write through it")
        if p.is_dir():
            raise TuneError(f"save: {p}: is a folder")
        if not p.parent.is_dir():
            raise TuneError(f"save: {p.parent}: no such folder")
        if self.source is not None and p.exists() and os.path.samefile(p, self.source):
            raise TuneError(f"save: {p}: is the scenario this page was opened on; save "
                            "under another name (its comments and layout would be lost)")
        if p.exists() and not overwrite:
            raise TuneError(f"save: {p}: exists; tick 'Overwrite an existing file' to "
                            "replace it, or choose another name")
        try:
            atomic_write(p, self.toml(p))
        except OSError as exc:
            raise TuneError(f"save: {p}: {exc.strerror or exc}") from exc
        return p


def k1_ceiling_of(scenario: Scenario, label: str) -> float | None:
    """For AST-MFTSM and its robust variant, the largest k1 at which the linearised law with
    k1 held is stable on every joint (:func:`cdm_arm.control.tuning.k1_ceiling`;
    0: none is); ``None`` for the other controllers."""
    from cdm_arm.control.tuning import k1_ceiling

    table = scenario.data.get("controllers", {}).get(label, {})
    kind = table.get("type", label)
    if kind not in ("astmftsm", "astmftsm_robust"):
        return None
    gains = controller_class(kind).gains_class().as_dict() | {
        k: v for k, v in table.items() if k != "type" and not is_auto(v)}
    return float(k1_ceiling(scenario.run_model(), gains))


def _window(w: dict[str, Any]) -> str:
    win = w.get("window")
    return "none" if win is None else f"[{win[0]:.2g}, {win[1]:.2g}]"


# ---------------------------------------------------------------------- TOML
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, np.generic):
        return _toml_value(v.item())
    raise TuneError(f"cannot write {type(v).__name__} {v!r} to TOML")


def _toml_key(k: str) -> str:
    return k if k and all(c.isalnum() or c in "_-" for c in k) else json.dumps(k)


def dump_toml(data: dict[str, Any], prefix: str = "") -> str:
    """``data`` (tables, numbers, strings, booleans, lists) as TOML; ``None`` values left
    out."""
    lines = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in data.items()
             if not isinstance(v, dict) and v is not None]
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in data.items():
        if isinstance(v, dict):
            name = f"{prefix}.{_toml_key(k)}" if prefix else _toml_key(k)
            has_values = any(not isinstance(x, dict) for x in v.values()) or not v
            body = dump_toml(v, name)
            out += ("\n" if out else "") + (f"[{name}]\n" if has_values else "") + body
    return out
