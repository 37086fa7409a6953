"""The malformed-input corpus (tests/data/bad/cases.toml): every case raises our error naming
the file and the joint, key or value, and the CLI prints one line and exits 2."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import cdm_arm
from cdm_arm import load_arm
from cdm_arm.scenario import load_scenario

from .conftest import ARM_2DOF

BAD = Path(__file__).resolve().parent / "data" / "bad"
CASES = tomllib.loads((BAD / "cases.toml").read_text())["case"]


def feed(case: dict) -> None:
    path = BAD / case["file"]
    if case["feed"] == "arm":
        load_arm(path)
    elif case["feed"] == "transmission":
        load_arm(ARM_2DOF, transmission=path)
    else:
        load_scenario(path).validate()


def cli_args(case: dict) -> list[str]:
    path = str(BAD / case["file"])
    if case["feed"] == "transmission":
        return ["check", str(ARM_2DOF), "--transmission", path]
    return ["check", path]


def test_corpus_is_large_enough() -> None:
    assert len(CASES) >= 20
    assert all((BAD / c["file"]).is_file() for c in CASES)


@pytest.mark.parametrize("case", [c for c in CASES if c.get("expect") != "warning"],
                         ids=lambda c: c["file"])
def test_case_raises_our_error(case: dict) -> None:
    error_type = getattr(cdm_arm, case["error"])
    with pytest.raises(error_type) as info:
        feed(case)
    msg = str(info.value)
    assert case["file"] in msg
    for word in case["words"]:
        assert word in msg, (word, msg)


@pytest.mark.parametrize("case", CASES, ids=lambda c: c["file"])
def test_case_through_the_cli(case: dict) -> None:
    proc = subprocess.run([sys.executable, "-m", "cdm_arm.cli", *cli_args(case)],
                          capture_output=True, text=True, timeout=120)
    assert "Traceback" not in proc.stderr
    if case.get("expect") == "warning":
        assert proc.returncode == 0, proc.stderr
        for word in case["words"]:
            assert word in proc.stderr
        return
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert case["file"] in lines[0]
    for word in case["words"]:
        assert word in lines[0]
