"""``python -m cdm_arm.plant.native``: build the Pinocchio call shim now (``make`` runs it)."""

import sys

from . import status

line = status()
print(line)
sys.exit(0 if line.startswith("native") else 1)
