"""The CLI's habits, as in the tools of the ecosystem: usage and the command list on a bare
`cdm-arm`, `--version`, did-you-mean suggestions, one syntax for lists of controllers, a note
when a controller runs on automatic gains, every file written listed, `--no-plots`, one
exit-code rule, the compile notice only when compiling, one mesh line per arm, help text
without reST markup."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from cdm_arm import __version__
from cdm_arm.cli import build_parser, main
from cdm_arm.cli_support import RUN_FILES, _names
from cdm_arm.errors import EXIT_DIVERGED, EXIT_OK, EXIT_VIOLATION, did_you_mean
from cdm_arm.outdir import MANIFEST_NAME

from .conftest import ARM_2DOF, ROOT

PAPER = ROOT / "benchmarks" / "paper_2dof.toml"


def scenario(tmp_path: Path, only_tdc: bool = False, duration: float = 0.2) -> Path:
    text = PAPER.read_text().replace('arm = "../urdf/', f'arm = "{ROOT}/urdf/')
    text = text.replace("duration = 20.0", f"duration = {duration}")
    if only_tdc:  # the file configures tdc only
        head, _, rest = text.partition("[controllers.")
        tables = ["[controllers." + t for t in rest.split("[controllers.")]
        text = head + "".join(t for t in tables if t.startswith("[controllers.tdc]"))
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def test_bare_command_prints_usage_and_the_commands(capsys: pytest.CaptureFixture[str]
                                                    ) -> None:
    assert main([]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: cdm-arm")
    for command in ("run", "compare", "sweep", "check", "view", "tune"):
        assert re.search(rf"^\s+{command}\s+\S", err, re.M), command
    assert "cdm-arm: error: cdm-arm:" not in err


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"cdm-arm {__version__}"


def test_errors_name_the_command_once(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cdm-arm: error: run: the following arguments are required")
    assert main(["rnu", "x"]) == 2
    assert "did you mean 'run'?" in capsys.readouterr().err


def test_did_you_mean() -> None:
    assert did_you_mean("astmtfsm", ["astmftsm", "nftsm", "tdc"]) == " (did you mean 'astmftsm'?)"
    assert did_you_mean("zzz", ["astmftsm", "tdc"]) == ""
    assert did_you_mean("ur1", ["ur10", "ur3", "panda"]) == " (did you mean 'ur10' or 'ur3'?)"


def test_unknown_controller_names_the_option_and_suggests(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], no_simulation: list[str]) -> None:
    sc = scenario(tmp_path)
    assert main(["run", str(sc), "--controller", "astmtfsm", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--controller: unknown controller 'astmtfsm'" in err
    assert "did you mean 'astmftsm'" in err and "key" not in err
    assert main(["compare", str(sc), "--controllers", "astmftsm, tdcc", "--out",
                 str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert "--controllers: unknown controller 'tdcc' (did you mean 'tdc'?)" in err
    assert no_simulation == []


def test_unknown_robot_suggests_fixed_base_arms(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "ur55"]) == 2
    err = capsys.readouterr().err
    assert "did you mean 'ur5'" in err
    assert "'talos'" not in err and "'anymal'" not in err  # floating bases are not offered
    assert "'panda'" in err


def test_unknown_scenario_key_suggests(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                       ) -> None:
    sc = scenario(tmp_path)
    sc.write_text(sc.read_text().replace("duration = 0.2", "duraton = 0.2"))
    assert main(["check", str(sc)]) == 2
    assert "did you mean 'duration'" in capsys.readouterr().err


def test_one_syntax_for_lists_of_controllers() -> None:
    assert _names("astmftsm, tdc") == ["astmftsm", "tdc"]
    assert _names(["astmftsm,tdc", " nftsm "]) == ["astmftsm", "tdc", "nftsm"]
    parser = build_parser()
    new = parser.parse_args(["tune", "x.toml", "--controllers", "astmftsm, tdc"])
    old = parser.parse_args(["tune", "x.toml", "--controller", "astmftsm", "tdc"])
    assert _names([*(new.controller or []), *new.controllers]) == ["astmftsm", "tdc"]
    assert _names([*old.controller, *(old.controllers or [])]) == ["astmftsm", "tdc"]


def test_auto_gains_note_and_every_file_listed(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    sc = scenario(tmp_path, only_tdc=True)
    out = tmp_path / "run"
    assert main(["run", str(sc), "--controller", "astmftsm", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "no [controllers.<name>] table for astmftsm: it runs on automatic gains" in cap.err
    wrote = next(line for line in cap.out.splitlines() if line.startswith("wrote "))
    # Every result file, beside the folder's manifest (cdm-arm's own record of what it wrote)
    assert (out / MANIFEST_NAME).is_file()
    written = sorted(p.name for p in out.iterdir()
                     if not p.name.startswith(".") and p.name != MANIFEST_NAME)
    assert written == sorted(set(RUN_FILES) - {"partial.json"})
    assert all(str(out / name) in wrote for name in written)
    assert main(["run", str(sc), "--controller", "tdc", "--out", str(out), "--no-plots"]) == 0
    cap = capsys.readouterr()
    assert "automatic gains" not in cap.err  # tdc is configured by the file
    assert not list(out.glob("*.png"))


def test_sweep_exits_like_compare() -> None:
    from cdm_arm.runs.sweep_run import sweep_exit_code

    def summary(kept: float, diverged: int = 0) -> dict:
        return {"controllers": {"tdc": {"envelope_kept_fraction": 1.0, "diverged": 0},
                                "astmftsm": {"envelope_kept_fraction": kept,
                                             "diverged": diverged}}}

    assert sweep_exit_code(summary(1.0)) == EXIT_OK
    assert sweep_exit_code(summary(0.0)) == EXIT_VIOLATION
    assert sweep_exit_code(summary(0.5, diverged=1)) == EXIT_DIVERGED


def test_compile_notice_only_when_compiling(tmp_path: Path) -> None:
    """`kernels_cached` reads numba's own cache index: true once the kernels are cached
    (this process ran them), false for an empty cache folder (the next run compiles)."""
    from cdm_arm.control import make_controller
    from cdm_arm.engine import warmup
    from cdm_arm.engine.run import kernels_cached

    warmup()
    assert kernels_cached(make_controller("tdc", 2, 1e-3))
    code = ("from cdm_arm.engine.run import kernels_cached; "
            "print(kernels_cached())")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, env={"NUMBA_CACHE_DIR": str(tmp_path), "PATH": ""},
                          cwd=ROOT)
    assert proc.stdout.strip() == "False", proc.stderr


def test_missing_meshes_one_line_per_arm(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    from cdm_arm import load_arm
    from cdm_arm.model.arm import MissingMeshWarning

    text = ARM_2DOF.read_text()
    for link in ("upper_link", "fore_link"):
        for k in range(3):
            visual = (f'<visual><geometry><mesh filename="meshes/{link}_{k}.stl"/></geometry>'
                      "</visual>")
            text = text.replace(f'<link name="{link}">', f'<link name="{link}">{visual}', 1)
    path = tmp_path / "meshy.urdf"
    path.write_text(text)
    (tmp_path / "meshy.transmission.toml").write_text(
        ARM_2DOF.with_name("cable_arm_2dof.transmission.toml").read_text())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        load_arm(path)
    mesh = [w for w in caught if issubclass(w.category, MissingMeshWarning)]
    assert len(mesh) == 1 and len(mesh[0].message.meshes) == 6
    assert "6 mesh files not found" in str(mesh[0].message)
    assert main(["check", str(path)]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "6 mesh files not found" in err
    assert main(["check", str(path), "--verbose"]) == 0
    assert capsys.readouterr().err.count("mesh file not found:") == 6


def test_help_has_no_markup() -> None:
    parser = build_parser()
    texts = [parser.format_help()]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            texts += [p.format_help() for p in action.choices.values()]
    for text in texts:
        assert "``" not in text and not re.search(r":(mod|class|func|meth):", text), text
    assert all("exit codes: 0 every run kept its envelope" in t for t in texts[1:4])
