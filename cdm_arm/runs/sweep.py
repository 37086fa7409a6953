"""Sweep files: a scenario run many times with drawn variations. :class:`Sweep` (its runs,
seed, distributions) from :func:`load_sweep` (keys and distributions checked against the
scenario); running one is :mod:`.sweep_run`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from ..control import CONTROLLERS, make_controller
from ..errors import (
    ScenarioError,
    did_you_mean,
    read_toml,
)
from ..experiment.scenario import Scenario, load_scenario
from ..names import TEXT_MAX, BadName, check_text, plain_name, shorten, slug
from .batch import chunk_plan
from .variation import Variation

__all__ = ["Sweep", "load_sweep", "MAX_RUNS"]

#: Seed index per controller (the sorted order of the first three): frozen, see Sweep.
_SEED_INDEX = {"astmftsm": 0, "nftsm": 1, "tdc": 2}


# ---------------------------------------------------------------------- sweep files
_VAR_FIELDS = ("payload", "mass_scale", "stiffness_scale", "damping_scale",
               "disturbance_amplitude", "disturbance_omega", "noise_std", "tde_delay_steps")


@dataclass(frozen=True)
class Sweep:
    """A Monte Carlo sweep: scenario, controllers, run count and the distributions."""

    name: str
    scenario: Scenario
    controllers: tuple[str, ...]
    runs: int
    seed: int
    chunk_size: int | None
    sample: dict[str, Any]
    gains: dict[str, dict[str, Any]]
    source: Path | None = None

    def unequal_estimators(self) -> str | None:
        """``"unequal estimators: ..."`` when the controllers of the sweep do not share one TDE
        setting (a ``tde_*`` override in the scenario's controller tables, or a ``tde_*`` gain
        distribution of the sweep for some controllers); ``None`` when they do."""
        line = self.scenario.unequal_estimators(self.controllers)
        drawn = [f"[gains.{c}] draws {', '.join(k for k in g if k.startswith('tde_'))}"
                 for c, g in self.gains.items() if any(k.startswith("tde_") for k in g)]
        if not drawn:
            return line
        return (line or "unequal estimators:") + " " + "; ".join(drawn)

    def draws(self, controller: str) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray],
                                              np.ndarray]:
        """The sampled values: (variation fields, gains of ``controller``, noise seeds),
        each an array of ``runs`` values; the same field draws for every controller (common
        random numbers), gain draws from a generator of their own per controller. A TDE
        delay is rounded down to an integer."""
        rng = np.random.default_rng(self.seed)
        draws = {k: _draw(rng, spec, self.runs, k) for k, spec in self.sample.items()}
        # The controller's index in the original registry order fixes its draws: adding a
        # controller to the package must not change the variations of the others.
        grng = np.random.default_rng([self.seed, _SEED_INDEX.get(
            controller, len(_SEED_INDEX) + sorted(CONTROLLERS).index(controller))])
        gdraws = {k: _draw(grng, spec, self.runs, f"gains.{controller}.{k}")
                  for k, spec in self.gains.get(controller, {}).items()}
        for d in (draws, gdraws):
            if "tde_delay_steps" in d:
                d["tde_delay_steps"] = np.floor(d["tde_delay_steps"]).astype(np.int64)
        seeds = rng.integers(0, 2**31 - 1, size=self.runs)
        return draws, gdraws, seeds

    def variations(self, controller: str) -> list[Variation]:
        """The sampled variations (see :meth:`draws`)."""
        draws, gdraws, seeds = self.draws(controller)
        out = []
        for i in range(self.runs):
            kw = {k: _py(draws[k][i]) for k in draws}
            out.append(Variation(**kw, gains={k: _py(v[i]) for k, v in gdraws.items()},
                                 seed=int(seeds[i]), tag=i))
        return out

    def check_chunks(self, workers: int) -> None:
        """Each controller's chunk plan (:func:`chunk_plan`: the memory of a chunk) with
        ``workers`` workers, before any run."""
        noisy = self.sample.get("noise_std", 0) != 0
        for ctrl in self.controllers:
            try:
                chunk_plan(self.scenario, ctrl, self.runs, self.chunk_size, workers, False,
                           noisy)
            except ScenarioError as exc:
                raise ScenarioError(exc.reason, source=self.source, key=exc.key,
                                    value=exc.value) from None

    def check_draws(self) -> None:
        """Every drawn value valid, before any run: per controller, a controller built with
        the smallest and with the largest draw of each gain (the bounds of gains are
        one-sided), and the TDE delays within the run."""
        scenario = self.scenario
        n = scenario.build_arm().n_joints
        steps = scenario.steps()
        for ctrl in self.controllers:
            draws, gdraws, _ = self.draws(ctrl)
            base = dict(scenario.data.get("controllers", {}).get(ctrl, {}))
            base.pop("type", None)
            delays = [draws["tde_delay_steps"]] if "tde_delay_steps" in draws else []
            for gain, values in gdraws.items():
                key = f"gains.{ctrl}.{gain}"
                if gain == "tde_delay_steps":
                    delays.append(values)
                for v in (values.min(), values.max()):
                    try:
                        make_controller(ctrl, n, scenario.control_period,
                                        {**base, gain: _py(v)}, key=f"gains.{ctrl}")
                    except ScenarioError as exc:
                        raise ScenarioError(f"a drawn value {_py(v)!r}: {exc.reason}",
                                            source=self.source, key=key, value=_py(v)
                                            ) from None
            for d in delays:
                if d.size and int(d.max()) >= steps:
                    raise ScenarioError(f"a drawn TDE delay of {int(d.max())} control periods "
                                        f"is not shorter than the run ({steps} periods)",
                                        source=self.source, key="tde_delay_steps",
                                        value=int(d.max()))


def _py(x: Any) -> Any:
    return x.item() if isinstance(x, np.generic) else x


def _draw(rng: np.random.Generator, spec: Any, size: int, key: str) -> np.ndarray:
    """A distribution (checked by :func:`_check_distribution`): a number (fixed),
    {uniform = [lo, hi]}, {loguniform = [lo, hi]}, {choice = [...]}, {normal = [mean, std]}."""
    if isinstance(spec, int | float) and not isinstance(spec, bool):
        return np.full(size, spec)
    (kind, args), = spec.items()
    if kind == "uniform":
        return rng.uniform(args[0], args[1], size)
    if kind == "loguniform":
        return np.exp(rng.uniform(math.log(args[0]), math.log(args[1]), size))
    if kind == "normal":
        return rng.normal(args[0], args[1], size)
    if kind == "choice":
        return np.asarray(args)[rng.integers(0, len(args), size)]
    raise ScenarioError(f"unknown distribution {kind!r}", key=key, value=kind)


#: Largest ``runs`` of a sweep (per controller).
MAX_RUNS = 1_000_000


_DISTRIBUTIONS = ("uniform", "loguniform", "normal", "choice")


#: Variation field -> (lowest value, whether the lowest value itself is allowed, integer).
_FIELD_RANGE: dict[str, tuple[float, bool, bool]] = {
    "payload": (0.0, True, False), "mass_scale": (0.0, False, False),
    "stiffness_scale": (0.0, False, False), "damping_scale": (0.0, True, False),
    "disturbance_amplitude": (-math.inf, True, False),
    "disturbance_omega": (-math.inf, True, False), "noise_std": (0.0, True, False),
    "tde_delay_steps": (1.0, True, True),
}


_SWEEP_KEYS = ("name", "description", "scenario", "controllers", "runs", "seed", "chunk_size",
               "sample", "gains", "tde")


def _is_number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _check_distribution(spec: Any, key: str, source: Path,
                        lowest: tuple[float, bool, bool] | None = None) -> list[float]:
    """The values that bound a distribution's support (its ends, or every choice), after
    checking its form; ``lowest`` = (bound, bound allowed, integer) of the field."""
    def bad(msg: str, value: Any = spec) -> ScenarioError:
        return ScenarioError(msg, source=source, key=key, value=value)

    if _is_number(spec):
        if not math.isfinite(spec):
            raise bad(f"expected a finite number, got {spec!r}")
        ends = [float(spec)]
    else:
        if not (isinstance(spec, dict) and len(spec) == 1):
            raise bad("expected a number or one of {uniform, loguniform, normal, choice} = "
                      f"[...], got {spec!r}")
        (kind, args), = spec.items()
        if kind not in _DISTRIBUTIONS:
            raise bad(f"unknown distribution {kind!r}; choose one of {list(_DISTRIBUTIONS)}")
        if not (isinstance(args, list) and all(_is_number(a) for a in args)):
            raise bad(f"{kind} expects a list of numbers, got {args!r}")
        if any(not math.isfinite(a) for a in args):
            raise bad(f"{kind} expects finite numbers, got {args!r}")
        if kind == "choice":
            if not args:
                raise bad("choice expects at least one value, got []")
            ends = [float(a) for a in args]
        else:
            if len(args) != 2:
                raise bad(f"{kind} expects two numbers [" + (
                    "mean, std" if kind == "normal" else "low, high") + f"], got {args!r}")
            a, b = float(args[0]), float(args[1])
            if kind == "normal":
                if b < 0:
                    raise bad(f"normal expects std >= 0, got [{a:g}, {b:g}]")
                if lowest is not None and lowest[0] > -math.inf and b > 0:
                    raise bad(f"normal draws can fall below {lowest[0]:g}, the lowest value "
                              "of this field; use uniform or loguniform")
                ends = [a]
            else:
                if a > b:
                    raise bad(f"{kind} expects low <= high, got [{a:g}, {b:g}]")
                if kind == "uniform" and not math.isfinite(b - a):
                    raise bad(f"uniform range [{a:g}, {b:g}] is too wide to draw from")
                if kind == "loguniform" and a <= 0:
                    raise bad(f"loguniform expects 0 < low, got [{a:g}, {b:g}]")
                ends = [a, b]
    if lowest is not None:
        low, closed, integer = lowest
        for v in ends:
            if v < low or (v == low and not closed):
                raise bad(f"values must be {'>=' if closed else '>'} {low:g}, got {v:g}")
            if integer and v != int(v) and "uniform" not in (spec if isinstance(spec, dict)
                                                              else {}):
                raise bad(f"values must be integers, got {v:g}")
    return ends


def _sweep_name(data: Mapping[str, Any], path: Path) -> str:
    """The sweep's name (:func:`cdm_arm.names.plain_name`: it names the default output
    folder); without one, the slug of the file's stem."""
    if "name" not in data:
        return slug(path.stem) if path.stem else "sweep"
    name = data["name"]
    try:
        return plain_name(name, "sweep name")
    except BadName as exc:
        raise ScenarioError(f"{exc}: it names the output folder", source=path, key="name",
                            value=shorten(name)) from None


def _int_key(data: Mapping[str, Any], key: str, path: Path, default: int | None, low: int,
             high: int | None = None) -> int | None:
    if key not in data:
        return default
    v = data[key]
    if not (isinstance(v, int) and not isinstance(v, bool)) or v < low or (
            high is not None and v > high):
        rng = f">= {low}" + (f" and <= {high}" if high is not None else "")
        raise ScenarioError(f"expected an integer {rng}, got {v!r}", source=path, key=key,
                            value=v)
    return v


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file (see ``benchmarks/robustness_2dof.toml``)::

        name = "robustness_2dof"                # the output folder's name (plain name)
        scenario = "paper_2dof.toml"            # relative to the sweep file
        controllers = ["astmftsm", "nftsm", "tdc"]
        runs = 500                              # per controller, 1 .. 1e6
        seed = 2024                             # >= 0
        chunk_size = 50                         # optional, >= 1
        [sample]                                # Variation fields
        payload = {uniform = [0.0, 0.3]}
        noise_std = {choice = [0.0, 1e-5, 1e-4]}
        [gains.astmftsm]                        # optional gain distributions
        k3 = {uniform = [6.0, 10.0]}

    Everything is checked here, before any run, with the key path in the message: the keys,
    the scenario (validated as ``cdm-arm check`` does), the controllers (known, listed once),
    each distribution (its form, its support within the field's range: no negative payload,
    TDE delay within the run) and each gain distribution (known gain names; a controller
    built at each end of the support).
    """
    path = Path(path)
    data = read_toml(path, "sweep", ScenarioError)
    unknown = sorted(set(data) - set(_SWEEP_KEYS))
    if unknown:
        raise ScenarioError(f"unknown key{did_you_mean(unknown[0], _SWEEP_KEYS)}; allowed: "
                            f"{list(_SWEEP_KEYS)}", source=path,
                            key=unknown[0], value=unknown[0])
    name = _sweep_name(data, path)
    if "description" in data:
        try:
            check_text(data["description"], "description", TEXT_MAX, multiline=True,
                       empty=True)
        except BadName as exc:
            raise ScenarioError(str(exc), source=path, key="description",
                                value=shorten(data["description"])) from None
    if "scenario" not in data:
        raise ScenarioError("missing required field (the scenario file, relative to this "
                            "one)", source=path, key="scenario")
    if not isinstance(data["scenario"], str) or not data["scenario"]:
        raise ScenarioError(f"expected a file name, got {data['scenario']!r}", source=path,
                            key="scenario", value=data["scenario"])
    scenario = load_scenario((path.parent / data["scenario"]).resolve())
    if "tde" in data:
        # The sweep's estimator for every controller: the scenario's [tde] replaced.
        scenario = scenario.with_tde(data["tde"], source=path)
    scenario.validate()
    if "controllers" in data:
        controllers = data["controllers"]
        if not (isinstance(controllers, list) and all(isinstance(c, str) for c in controllers)):
            raise ScenarioError(f"expected a list of controller names, got {controllers!r}",
                                source=path, key="controllers", value=controllers)
    else:
        controllers = scenario.controller_names()
    if not controllers:
        raise ScenarioError(f"no controller to run; list some of {sorted(CONTROLLERS)}",
                            source=path, key="controllers", value=controllers)
    for c in controllers:
        if c not in CONTROLLERS:
            raise ScenarioError(f"unknown controller {c!r}{did_you_mean(c, CONTROLLERS)}; "
                                f"choose from {sorted(CONTROLLERS)}",
                                source=path, key="controllers", value=c)
    dup = sorted({c for c in controllers if controllers.count(c) > 1})
    if dup:
        raise ScenarioError(f"controller {dup[0]!r} listed twice", source=path,
                            key="controllers", value=dup[0])
    runs = _int_key(data, "runs", path, 100, 1, MAX_RUNS)
    seed = _int_key(data, "seed", path, 0, 0)
    chunk_size = _int_key(data, "chunk_size", path, None, 1)
    sample = data.get("sample", {})
    if not isinstance(sample, dict):
        raise ScenarioError("expected a table of Variation fields", source=path, key="sample",
                            value=sample)
    steps = scenario.steps()
    for k, spec in sample.items():
        if k not in _VAR_FIELDS:
            raise ScenarioError(f"unknown variation field; allowed: {list(_VAR_FIELDS)}",
                                source=path, key=f"sample.{k}", value=k)
        ends = _check_distribution(spec, f"sample.{k}", path, _FIELD_RANGE[k])
        if k == "tde_delay_steps" and max(ends) >= steps:
            raise ScenarioError(f"TDE delay up to {max(ends):g} control periods is not "
                                f"shorter than the run ({steps} periods)", source=path,
                                key=f"sample.{k}", value=spec)
    gains = data.get("gains", {})
    if not isinstance(gains, dict):
        raise ScenarioError("expected a table per controller", source=path, key="gains",
                            value=gains)
    for ctrl, table in gains.items():
        _check_gain_distributions(scenario, ctrl, table, controllers, path)
    sweep = Sweep(name=name, scenario=scenario, controllers=tuple(controllers), runs=runs,
                  seed=seed, chunk_size=chunk_size, sample=dict(sample), gains=dict(gains),
                  source=path)
    sweep.check_draws()
    sweep.check_chunks(1)  # the memory of a chunk, with one worker (the least)
    return sweep


def _check_gain_distributions(scenario: Scenario, ctrl: str, table: Any,
                              controllers: Sequence[str], path: Path) -> None:
    """Gain names of the controller's gains class; a controller built at each end of each
    gain's support (the others at the scenario's values) must be valid."""
    key = f"gains.{ctrl}"
    if ctrl not in controllers:
        raise ScenarioError(f"not a controller of this sweep ({list(controllers)})",
                            source=path, key=key, value=ctrl)
    if not isinstance(table, dict):
        raise ScenarioError("expected a table of gain distributions", source=path, key=key,
                            value=table)
    names = {f.name for f in fields(CONTROLLERS[ctrl].gains_class)}
    base = scenario.controller_gains(ctrl)[1]
    n = scenario.build_arm().n_joints
    booleans = {f.name for f in fields(CONTROLLERS[ctrl].gains_class)
                if isinstance(f.default, bool)}
    for gain, spec in table.items():
        if gain not in names:
            raise ScenarioError(f"unknown gain{did_you_mean(gain, names)}; "
                                f"{CONTROLLERS[ctrl].gains_class.__name__} has "
                                f"{sorted(names)}", source=path, key=f"{key}.{gain}",
                                value=gain)
        if gain in booleans:
            raise ScenarioError(f"{gain} is a switch (true or false), not a number: a sweep "
                                "cannot draw it; set it in the scenario's controller table, "
                                "or sweep a variant", source=path, key=f"{key}.{gain}",
                                value=spec)
        for v in _check_distribution(spec, f"{key}.{gain}", path):
            value: Any = int(v) if gain == "tde_delay_steps" and v == int(v) else v
            try:
                make_controller(ctrl, n, scenario.control_period, {**base, gain: value},
                                key=key)
            except ScenarioError as exc:
                raise ScenarioError(f"at {v:g}: {exc.reason}", source=path,
                                    key=f"{key}.{gain}", value=v) from None


