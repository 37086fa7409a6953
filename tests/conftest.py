"""Shared fixtures: the arms every test module uses, loaded once per session."""

from __future__ import annotations

import signal
import warnings
from pathlib import Path

import pytest

from cdm_arm import Arm, DefaultTransmissionWarning, load_arm

ROOT = Path(__file__).resolve().parent.parent
ARM_2DOF = ROOT / "urdf" / "cable_arm_2dof.urdf"

# A test run started as a background job of a non-interactive shell (`make test &` in a
# script) inherits SIGINT ignored, and so would every process a test starts: the Ctrl-C tests
# then fail, and one waited for ever (seen 2026-12-17). A handler here is reset to the
# default in each child at exec, so the children get SIGINT as from a terminal.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def load_quiet(source: str | Path) -> Arm:
    """load_arm without the default-transmission warning (expected for UR5 and Panda)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultTransmissionWarning)
        return load_arm(source)


@pytest.fixture(scope="session")
def arm2() -> Arm:
    return load_arm(ARM_2DOF)


@pytest.fixture(scope="session")
def ur5() -> Arm:
    return load_quiet("ur5")


@pytest.fixture(scope="session")
def panda() -> Arm:
    return load_quiet("panda")


@pytest.fixture(scope="session", params=["cable_arm_2dof", "ur5", "panda"])
def any_arm(request: pytest.FixtureRequest, arm2: Arm, ur5: Arm, panda: Arm) -> Arm:
    return {"cable_arm_2dof": arm2, "ur5": ur5, "panda": panda}[request.param]


@pytest.fixture
def no_simulation(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Records every simulation that starts (fused engine or reference loop): a test of an
    input refused "before any work" asserts the list stays empty. This replaces the wall-clock
    bound those tests once had (it failed on a loaded machine and proved nothing about work)."""
    import importlib

    core = importlib.import_module("cdm_arm.engine.core")
    loop = importlib.import_module("cdm_arm.simulation.closed_loop")

    started: list[str] = []
    run, simulate = core.Engine.run, loop.simulate

    def engine_run(self, *a, **k):  # type: ignore[no-untyped-def]
        started.append("engine")
        return run(self, *a, **k)

    def reference_run(*a, **k):  # type: ignore[no-untyped-def]
        started.append("reference")
        return simulate(*a, **k)

    monkeypatch.setattr(core.Engine, "run", engine_run)
    monkeypatch.setattr(loop, "simulate", reference_run)
    return started
