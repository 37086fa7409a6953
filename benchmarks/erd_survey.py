"""Survey: every robot of example-robot-data through ``load_arm``, as a new user would try it.

Prints a Markdown table, one row per robot of the installed example-robot-data loaders (no
network): whether cdm_arm loads it (joints, what the loader changed) or refuses it and why,
and, for comparison, whether Pinocchio's own fixed-base build of the same URDF (continuous
joints as Pinocchio models them, nothing locked) has a positive definite M(q) at the neutral
pose and 16 random poses (eig_min > 1e-9 eig_max, the criterion of cdm_arm.model.model_check).

    python benchmarks/erd_survey.py            # the table in docs/arms.md ("Arms that load")
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin

from cdm_arm import Arm, ArmNotice, CdmArmError, DefaultTransmissionWarning, load_arm
from cdm_arm.model.model_check import MASS_MATRIX_REL_TOL
from cdm_arm.model.urdf_check import check_urdf_text


def raw_pinocchio_pd(urdf: Path, samples: int = 16) -> str:
    """'yes' / 'no (ratio)' for Pinocchio's plain fixed-base build of ``urdf``."""
    import os
    import sys

    sys.stderr.flush()
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)  # urdfdom's Error: lines (reported by load_arm's column)
    try:
        model = pin.buildModelFromUrdf(str(urdf))
    except Exception as exc:  # noqa: BLE001 - report, do not stop the survey
        return f"build fails ({type(exc).__name__})"
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
    if model.nv == 0:
        return "no joint"
    data = model.createData()
    lo = np.maximum(model.lowerPositionLimit, -np.pi)
    hi = np.minimum(model.upperPositionLimit, np.pi)
    np.random.seed(0)  # pin.randomConfiguration draws from numpy's global generator
    worst = np.inf
    for k in range(samples + 1):
        q = pin.neutral(model) if k == 0 else pin.randomConfiguration(model, lo, np.maximum(hi, lo))
        M = pin.crba(model, data, q)
        eig = np.linalg.eigvalsh(np.triu(M) + np.triu(M, 1).T)
        worst = min(worst, eig[0] / eig[-1] if eig[-1] > 0 else -np.inf)
    return "yes" if worst > MASS_MATRIX_REL_TOL else f"no ({worst:.1e})"


def short(text: str, limit: int = 150) -> str:
    text = text.replace("|", "/")
    return text if len(text) <= limit else text[: limit - 3] + "..."


def changes(arm: Arm) -> str:
    types = check_urdf_text(arm.urdf_path.read_text(encoding="utf-8"), arm.urdf_path).joint_types
    out = []
    for line in arm.notices:
        if line.startswith("locked at 0"):
            out.append(f"{len(arm.locked_joints)} joint(s) locked")
        elif line.startswith("continuous"):
            count = sum(types[j] == "continuous" for j in arm.unbounded_joints)
            out.append(f"{count} continuous -> unbounded")
        elif "limits [0, 0]" in line:
            out.append("[0, 0] limits dropped")
        elif line.startswith("example-robot-data maps"):
            out.append(f"notice: loads {arm.urdf_path.name}")
        elif "desk arm" in line:
            out.append("free flyer of example-robot-data -> fixed base (desk arm)")
        else:
            out.append(short(line, 60))
    return "; ".join(out) or "none"


def quiet_load(source: str | Path) -> tuple[Arm | None, str]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultTransmissionWarning)
        warnings.simplefilter("ignore", ArmNotice)
        try:
            return load_arm(source), ""
        except CdmArmError as exc:
            return None, str(exc).removeprefix(f"{source}: ")


def main() -> None:
    from example_robot_data.robots_loader import ROBOTS
    from example_robot_data.utils import getModelPath

    print("| robot | cdm_arm | joints | changed | Pinocchio fixed-base M(q) PD | load [s] |")
    print("|---|---|---|---|---|---|")
    counts = {"loads": 0, "refused": 0}
    for name in sorted(ROBOTS):
        cls = ROBOTS[name]
        urdf = None
        if cls.urdf_filename:
            sub = Path(cls.path, cls.urdf_subpath, cls.urdf_filename)
            urdf = Path(getModelPath(str(sub))) / sub
        raw = raw_pinocchio_pd(urdf) if urdf is not None else "SDF file"
        t0 = time.perf_counter()
        arm, reason = quiet_load(name)
        dt = time.perf_counter() - t0
        if arm is None:
            counts["refused"] += 1
            if reason.startswith("floating base"):
                status = "refused: floating base"
                if urdf is not None:  # what its URDF gives with the root fixed to the world
                    fixed, why = quiet_load(urdf)
                    status += (f" (its URDF by path, root fixed: {fixed.n_joints} joints)"
                               if fixed is not None else f" (its URDF by path: {short(why, 80)})")
            else:
                status = "refused: " + short(reason)
            print(f"| {name} | {status} | | | {raw} | {dt:.2f} |")
        else:
            counts["loads"] += 1
            print(f"| {name} | loads | {arm.n_joints} | {changes(arm)} | {raw} | {dt:.2f} |")
    print(f"\n{counts['loads']} load, {counts['refused']} refused, of {len(ROBOTS)} robots "
          f"(pinocchio {pin.__version__})")


if __name__ == "__main__":
    main()
