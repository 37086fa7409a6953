"""The native shim's cache (cdm_arm.plant.native): a damaged cached .so is detected by the checksum
beside it and rebuilt, never loaded (a truncated one used to crash the process with SIGBUS).

The "compiler" here is a script that copies the real shim, so the rebuild takes no time."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from cdm_arm.plant import native

LIB = native.load()
pytestmark = pytest.mark.skipif(
    LIB is None, reason=f"optional native calls unavailable (C++ compiler): {native.status()}")

FAKE_CXX = """#!/bin/sh
if [ "$1" = "--version" ]; then echo "copying-cxx 1"; exit 0; fi
out=""
while [ $# -gt 0 ]; do [ "$1" = "-o" ] && out="$2"; shift; done
cp "$GOOD_SO" "$out"
"""


def _load(env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", "from cdm_arm.plant import native; "
                           "lib = native.load(); print(lib.path if lib else native.status())"],
                          capture_output=True, text=True, timeout=120, env=env)


@pytest.mark.parametrize("checksum_file", [True, False], ids=["checksum", "legacy-no-checksum"])
def test_truncated_cache_is_rebuilt(tmp_path: Path, checksum_file: bool) -> None:
    cxx = tmp_path / "cxx"
    cxx.write_text(FAKE_CXX)
    cxx.chmod(0o755)
    env = {**os.environ, "CDM_ARM_CACHE": str(tmp_path / "cache"), "CXX": str(cxx),
           "GOOD_SO": str(LIB.path), "CDM_ARM_NATIVE": "1"}
    first = _load(env)
    assert first.returncode == 0, first.stderr
    so = Path(first.stdout.strip())
    assert so.parent == tmp_path / "cache" and so.read_bytes() == LIB.path.read_bytes()
    sums = so.with_name(so.name + ".sha256")
    assert sums.is_file()
    good = so.read_bytes()
    so.write_bytes(good[: len(good) // 2])  # a truncated cache file
    if not checksum_file:
        sums.unlink()
    second = _load(env)
    assert second.returncode == 0, second.stderr  # no SIGBUS, no traceback
    assert second.stdout.strip() == str(so)
    assert so.read_bytes() == good
    if checksum_file:
        assert "damaged" in second.stderr
    assert sums.read_text().split()[0] == native.hashlib.sha256(good).hexdigest()
