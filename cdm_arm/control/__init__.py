"""Controllers: the paper's AST-MFTSM, its robust variant (issue 11) and the baselines AST-NFTSM
and TDC, sharing one TDE.

Each controller is one module: a gains dataclass (:class:`~cdm_arm.control.base.Gains`), its
law written once as a compiled function, the layout of its parameter and state vectors
declared once (:class:`~cdm_arm.control.layout.Layout`), and a
:class:`~cdm_arm.control.tde_law.TdeController` subclass (the TDE blocks written once; a
:class:`~cdm_arm.control.law.CompiledController`) that packs the gains (see
:mod:`cdm_arm.control.law` for the interface and a minimal example). Both engines run the same
law; the fused engine knows no controller by name.

Adding one to the package: write ``cdm_arm/control/<name>.py`` and add it to
:data:`CONTROLLERS`. A controller outside the package needs no registration: a scenario's
``type = "path/to/file.py:ClassName"`` (or the CLI's ``--controller path/to/file.py:ClassName``)
loads it by path (:func:`load_controller_class`). A plain :class:`Controller` (NumPy
``compute``, no compiled law) runs too, in the reference engine.
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..errors import ScenarioError, did_you_mean
from .astmftsm import AstMftsm, AstMftsmGains
from .astmftsm_robust import AstMftsmRobust, AstMftsmRobustGains
from .base import Controller, Gains, Observation
from .law import CompiledController, law_addresses
from .nftsm import Nftsm, NftsmGains
from .tdc import Tdc, TdcGains
from .tde import TimeDelayEstimator

__all__ = [
    "AstMftsm", "AstMftsmGains", "AstMftsmRobust", "AstMftsmRobustGains", "CONTROLLERS",
    "CompiledController", "Controller", "Gains",
    "Nftsm", "NftsmGains", "Observation", "Tdc", "TdcGains", "TimeDelayEstimator",
    "controller_class", "is_path_spec", "law_addresses", "load_controller_class",
    "make_controller",
]

#: name -> controller class (its gains dataclass is ``cls.gains_class``).
CONTROLLERS: dict[str, type[Controller]] = {
    "astmftsm": AstMftsm,
    "astmftsm_robust": AstMftsmRobust,
    "nftsm": Nftsm,
    "tdc": Tdc,
}


def is_path_spec(name: str) -> bool:
    """``path/to/file.py:ClassName`` rather than a registered name."""
    return ".py:" in name


def load_controller_class(spec: str, key: str = "controller") -> type[Controller]:
    """The controller class named by ``path/to/file.py:ClassName``, loaded by path and
    checked against the interface (a :class:`Controller` subclass with a ``name``, and a
    ``gains_class`` that is a :class:`Gains` dataclass or ``None``)."""
    path_s, _, cls_name = spec.rpartition(":")
    path = Path(path_s).expanduser()
    if not path.is_file():
        raise ScenarioError(f"controller file not found: {path_s}", key=key, value=spec)
    if not cls_name.isidentifier():
        raise ScenarioError(f"expected path/to/file.py:ClassName, got {spec!r}", key=key,
                            value=spec)
    # A stable module name per file content: numba's cache of the file's compiled law (kept
    # beside the file, invalidated when the file changes) refers to the module by name.
    digest = hashlib.sha1(path.read_bytes()).hexdigest()[:16]
    mod_name = f"cdm_arm_user_{path.stem}_{digest}"
    try:
        mod = sys.modules.get(mod_name)
        if mod is None:
            loader_spec = importlib.util.spec_from_file_location(mod_name, path)
            assert loader_spec is not None and loader_spec.loader is not None
            mod = importlib.util.module_from_spec(loader_spec)
            sys.modules[mod_name] = mod
            loader_spec.loader.exec_module(mod)
    except BaseException as exc:  # noqa: BLE001 - the user's file: SystemExit, a raised
        # KeyboardInterrupt included, is theirs: reported in one line, never an exit 0
        sys.modules.pop(mod_name, None)
        raise ScenarioError(f"cannot load controller file {path_s}: "
                            f"{type(exc).__name__}: {exc}", key=key, value=spec) from None
    cls = getattr(mod, cls_name, None)
    if cls is None:
        raise ScenarioError(f"{path_s} has no class {cls_name!r}", key=key, value=spec)
    problems = []
    if not (inspect.isclass(cls) and issubclass(cls, Controller)):
        problems.append("is not a subclass of cdm_arm.control.Controller")
    else:
        if not isinstance(getattr(cls, "name", None), str):
            problems.append("has no `name` (a str class attribute)")
        if inspect.isabstract(cls):
            missing = sorted(getattr(cls, "__abstractmethods__", ()))
            problems.append(f"does not implement {missing}")
        g = cls.gains_class
        if g is not None and not (inspect.isclass(g) and issubclass(g, Gains)):
            problems.append("has a `gains_class` that is not a cdm_arm.control.Gains dataclass")
        if issubclass(cls, CompiledController) and not hasattr(cls, "law"):
            problems.append("is a CompiledController without a `law`")
    if problems:
        raise ScenarioError(f"{path_s}:{cls_name} {'; '.join(problems)}", key=key, value=spec)
    return cls


def controller_class(name: str, key: str = "controller") -> type[Controller]:
    """A registered controller's class, or one loaded by path (``file.py:ClassName``)."""
    if is_path_spec(name):
        return load_controller_class(name, key)
    if name not in CONTROLLERS:
        raise ScenarioError(
            f"unknown controller {name!r}{did_you_mean(name, CONTROLLERS)}; choose one of "
            f"{sorted(CONTROLLERS)} or give "
            f"path/to/file.py:ClassName", key=key, value=name,
        )
    return CONTROLLERS[name]


def make_controller(
    name: str, n: int, dt: float, gains: Mapping[str, Any] | Gains | None = None,
    key: str | None = None,
) -> Controller:
    """Build controller ``name`` (registered, or ``path/to/file.py:ClassName``) for ``n``
    joints at control period ``dt`` [s].

    ``gains`` overrides the defaults (a mapping of gain names, or the gains dataclass).
    """
    cls = controller_class(name, key or "controller")
    gains_cls = cls.gains_class
    if gains_cls is None:
        if gains:
            raise ScenarioError(f"controller {name!r} takes no gains", key=key or "gains",
                                value=sorted(gains) if isinstance(gains, Mapping) else gains)
        return cls(n, dt)  # type: ignore[call-arg]
    if gains is None:
        g = gains_cls()
    elif isinstance(gains, Gains):
        g = gains
    else:
        g = gains_cls.from_mapping(gains, key=key or f"controllers.{name}")
    return cls(n, dt, g)  # type: ignore[call-arg]
