"""Shared fixtures: the arms every test module uses, loaded once per session."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

from cdm_arm import Arm, DefaultTransmissionWarning, load_arm

ROOT = Path(__file__).resolve().parent.parent
ARM_2DOF = ROOT / "urdf" / "cable_arm_2dof.urdf"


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
