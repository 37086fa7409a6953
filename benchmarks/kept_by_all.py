"""Mean worst-joint RMS error of each controller of a sweep over the runs that *every*
controller kept (issue 20): the report's mean counts a lost run up to its violation, so a law
that loses a run later, after a longer struggle, counts a larger error there; over the common
runs every law is scored on the same arms.

    .venv/bin/python benchmarks/kept_by_all.py OUT_DIR [OUT_DIR ...]   (folders of `cdm-arm sweep`)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="+", type=Path)
    args = ap.parse_args(argv)
    for out in args.out:
        runs: dict[str, list[dict]] = {}
        with open(out / "runs.jsonl", encoding="utf-8") as f:
            for line in f:
                row = json.loads(line)
                runs.setdefault(row["controller"], []).append(row)
        count = min(len(rows) for rows in runs.values())
        kept = [all(rows[i]["completed"] and rows[i]["envelope_violation"] is None
                    for rows in runs.values()) for i in range(count)]
        common = sum(kept)
        print(f"{out}: {common} of {count} runs kept by every controller")
        if not common:
            continue
        for name, rows in runs.items():
            worst = [max(rows[i]["rms_error"]) for i in range(count) if kept[i]]
            print(f"  {name}: mean worst-joint RMS e over them {sum(worst) / common:.3g} rad")
    return 0


if __name__ == "__main__":
    sys.exit(main())
