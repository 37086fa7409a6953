"""The malformed-input corpus (tests/data/bad/cases.toml): every case raises our error naming
the file and the joint, key or value, and the CLI prints one line and exits 2."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

import cdm_arm
import cdm_arm.cli
from cdm_arm import SimulationResult, load_arm
from cdm_arm.experiment.scenario import load_scenario, run_scenario

from .conftest import ARM_2DOF

BAD = Path(__file__).resolve().parent / "data" / "bad"
CASES = tomllib.loads((BAD / "cases.toml").read_text())["case"]


def feed(case: dict) -> None:
    path = BAD / case["file"]  # an absolute "file" (made by a test) stays as it is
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
def test_case_through_the_cli(case: dict, capsys: pytest.CaptureFixture[str],
                              no_simulation: list[str]) -> None:
    """`cdm-arm check` on every case (in this process: cli.main catches what it reports, so
    an escaping exception fails the test; real processes are run by the tests below)."""
    code = cdm_arm.cli.main(cli_args(case))
    err = capsys.readouterr().err
    assert no_simulation == []
    if case.get("expect") == "warning":
        assert code == 0, err
        for word in case["words"]:
            assert word in err
        return
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, lines
    assert case["file"] in lines[0]
    for word in case["words"]:
        assert word in lines[0]


def test_cases_in_real_processes() -> None:
    """A sample of the corpus through `python -m cdm_arm.cli` (exit 2, one line, no
    traceback in a fresh interpreter)."""
    for case in (CASES[0], next(c for c in CASES if c["feed"] == "transmission"),
                 next(c for c in CASES if c["file"] == "sc_deep_nesting.toml")):
        proc = subprocess.run([sys.executable, "-m", "cdm_arm.cli", *cli_args(case)],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1


# ---------------------------------------------------------------------- issue 14
SPECIALS = tomllib.loads((BAD / "cases.toml").read_text())["special"]
VALID = Path(__file__).resolve().parent / "data" / "valid"
VALID_CASES = tomllib.loads((VALID / "cases.toml").read_text())["case"]


def cli_in_process(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = cdm_arm.cli.main(list(args))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.parametrize("case", [c for c in CASES if c["feed"] == "scenario"],
                         ids=lambda c: c["file"])
def test_scenario_case_through_run(case: dict, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str],
                                   no_simulation: list[str]) -> None:
    """`cdm-arm run` on every bad scenario: exit 2, one line naming the file, within seconds,
    no simulation started and no output folder created."""
    out = tmp_path / "out"
    code, _, err = cli_in_process(capsys, "run", str(BAD / case["file"]), "--controller",
                                  "astmftsm", "--out", str(out), "--quiet")
    assert no_simulation == []
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and case["file"] in lines[0], lines
    assert not out.exists()


def _make_special(case: dict, tmp_path: Path) -> Path:
    if case["make"] == "fifo":
        path = tmp_path / ("input.urdf" if case["feed"] == "arm" else "input.toml")
        os.mkfifo(path)
        return path
    if case["make"] == "directory":
        path = tmp_path / "folder.toml"
        path.mkdir()
        return path
    if case["make"] == "oversized":
        path = tmp_path / "big.toml"
        path.write_text("# " + "x" * (5 * 1024 * 1024) + "\n")
        return path
    return Path(case["make"])


@pytest.mark.parametrize("case", SPECIALS, ids=lambda c: f"{c['make']}-{c['feed']}")
def test_special_files_refused_without_blocking(case: dict, tmp_path: Path) -> None:
    """A FIFO (nobody writes it), /dev/zero, a folder or a 5 MiB file: our error naming the
    file, at once (a blocking read would hang the test: the CLI call has a timeout)."""
    path = _make_special(case, tmp_path)
    error_type = getattr(cdm_arm, case["error"])
    with pytest.raises(error_type) as info:
        feed({**case, "file": path})
    for word in (str(path), *case["words"]):
        assert word in str(info.value), (word, str(info.value))
    assert "not found" not in str(info.value)
    args = (["check", str(ARM_2DOF), "--transmission", str(path)]
            if case["feed"] == "transmission" else ["check", str(path)])
    # The timeout catches a blocking read (a hang); it is not a speed bound: a process that
    # imports Pinocchio on a loaded machine can take tens of seconds to start.
    proc = subprocess.run([sys.executable, "-m", "cdm_arm.cli", *args], capture_output=True,
                          text=True, timeout=180)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def _strict_json(text: str) -> dict:
    def refuse(name: str) -> None:
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


@pytest.mark.parametrize("case", VALID_CASES, ids=lambda c: c["file"])
def test_valid_case_completes(case: dict, tmp_path: Path,
                              capsys: pytest.CaptureFixture[str]) -> None:
    """Valid inputs that once crashed after the run: a complete run folder whose metrics.json
    is strict JSON, read back by SimulationResult.load."""
    out = tmp_path / "run"
    args = ["run", str(VALID / case["file"]), "--controller", case["controller"], "--out",
            str(out), "--no-plots"]
    if case["file"] == "diverges.toml":  # one in a real process
        proc = subprocess.run([sys.executable, "-m", "cdm_arm.cli", *args],
                              capture_output=True, text=True, timeout=120)
        code, stdout, stderr = proc.returncode, proc.stdout, proc.stderr
    else:
        code, stdout, stderr = cli_in_process(capsys, *args)
    assert code == case["exit"], stderr
    assert "Traceback" not in stderr
    for word in case["words"]:
        assert word in stdout, stdout
    metrics = _strict_json((out / "metrics.json").read_text())
    assert metrics["controller"] == case["controller"]
    assert not (out / "partial.json").exists()
    result = SimulationResult.load(out)
    if "samples" in case:  # recorded samples (record_every)
        assert len(result.t) == case["samples"]
    if case["exit"] == 4:
        assert metrics["diverged"] and not metrics["reached_end"]
    else:
        assert metrics["reached_end"]


def test_unbounded_values_round_trip(tmp_path: Path) -> None:
    """inf in the metadata is written as "inf" and read back as a float; a scenario called
    "inf" stays a string."""
    sc = load_scenario(VALID / "torque_limit_inf.toml")
    result = run_scenario(sc, "tdc", progress=False, engine="reference")
    result.meta["scenario"] = "inf"
    result.save(tmp_path, threshold=math.inf)
    text = (tmp_path / "metrics.json").read_text()
    metrics = _strict_json(text)
    assert metrics["convergence_threshold"] == "inf"
    assert metrics["meta"]["faults"]["torque_limit"] == "inf"
    back = SimulationResult.load(tmp_path)
    assert back.meta["faults"]["torque_limit"] == math.inf
    assert back.meta["scenario"] == "inf"
    assert np.array_equal(back.q, result.q)


def test_compare_runs_every_controller_without_envelope(tmp_path: Path) -> None:
    """compare on a scenario without [envelope] (inf bounds in every run's metadata) runs and
    saves every controller, then writes its report."""
    out = tmp_path / "cmp"
    assert cdm_arm.cli.main(["compare", str(VALID / "no_envelope.toml"), "--out", str(out),
                             "--quiet", "--no-plots", "--controllers", "astmftsm,tdc"]) == 0
    for name in ("astmftsm", "tdc"):
        _strict_json((out / name / "metrics.json").read_text())
    assert (out / "report.md").is_file() and not (out / "partial.json").exists()


def test_memory_refusal_gives_a_way_out_that_fits() -> None:
    """The record_every the memory refusal proposes is one that passes the same check."""
    sc = load_scenario(BAD / "sc_duration_1e5.toml")
    with pytest.raises(cdm_arm.ScenarioError) as info:
        sc.validate()
    msg = str(info.value)
    assert "--record-every" in msg, msg
    every = int(msg.split("--record-every ")[1].split(")")[0])
    sc.check_memory(2, every)  # no error
    with pytest.raises(cdm_arm.ScenarioError):
        sc.check_memory(2, max(1, every // 4))


def test_the_no_simulation_guard_sees_a_run(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                            no_simulation: list[str]) -> None:
    """The guard the refusal tests rely on does record a run that starts (it could otherwise
    pass by seeing nothing)."""
    code, _, err = cli_in_process(capsys, "run", str(BAD.parent / "valid" / "envelope_none.toml"),
                                  "--controller", "tdc", "--out", str(tmp_path / "o"),
                                  "--quiet", "--no-plots")
    assert code == 0, err
    assert "engine" in no_simulation
