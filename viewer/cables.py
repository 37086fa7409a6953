"""Cables in the viewer (issue 26): a run through a cable routing (``cable_*`` arrays in its
``trajectory.npz``) draws each cable as a line over the joints it crosses, coloured by its
tension against its upper bound (``viewer.scene.tension_colors``: green 0 through red at
the bound, grey while slack), and lists the tensions of the shown sample with their bounds.

The drawing is schematic (a routing file holds pulley radii, not pulley positions): cable j
runs from the base along the chain through the origin of every joint up to the last one it
crosses, then to the next joint's origin (or the end effector), drawn beside the arm on the
side that faces the initial camera (world −y, clear of the links' meshes), each cable a
little further out than the one before so that parallel cables show apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from cdm_arm.names import md_escape

__all__ = ["CableView", "read_cables", "cable_segments", "tension_text", "SLACK_COLOR"]

#: Colour of a slack cable.
SLACK_COLOR = (150, 150, 150)
#: Offset of the first cable from the arm, and the spacing of the next ones, along world −y,
#: as fractions of the arm's size.
OFFSET, SPACING = 0.06, 0.02


@dataclass(frozen=True)
class CableView:
    """The cable arrays of one run.

    Attributes:
        names: Cable names (c).
        tensions: Plant tensions [N], (N, c).
        slack: Slack flags, (N, c).
        tension_min, tension_max: Bounds [N], (c,).
        routing: R [m], (c, n).
    """

    names: tuple[str, ...]
    tensions: np.ndarray
    slack: np.ndarray
    tension_min: np.ndarray
    tension_max: np.ndarray
    routing: np.ndarray


def read_cables(z: Any, n_samples: int, n_joints: int) -> CableView | None:
    """The cables of an open trajectory.npz, or None when it holds none; ValueError when the
    arrays do not fit together (the caller names the file)."""
    if "cable_tensions" not in z.files:
        return None
    names = tuple(str(s) for s in np.asarray(z["cable_names"]))
    view = CableView(names, np.asarray(z["cable_tensions"], float),
                     np.asarray(z["cable_slack"], bool), np.asarray(z["cable_tension_min"], float),
                     np.asarray(z["cable_tension_max"], float),
                     np.asarray(z["cable_routing"], float))
    c = len(names)
    for key, arr, shape in (("cable_tensions", view.tensions, (n_samples, c)),
                            ("cable_slack", view.slack, (n_samples, c)),
                            ("cable_tension_min", view.tension_min, (c,)),
                            ("cable_tension_max", view.tension_max, (c,)),
                            ("cable_routing", view.routing, (c, n_joints))):
        if arr.shape != shape:
            raise ValueError(f"array '{key}' has shape {arr.shape}, expected {shape}")
    return view


def cable_segments(joints: np.ndarray, end: np.ndarray, routing: np.ndarray,
                   size: float) -> tuple[np.ndarray, np.ndarray]:
    """(segments (S, 2, 3), cable of each segment (S,)): each cable's polyline through the
    joint origins ``joints`` (n, 3) up to its last crossed joint, then to the next joint
    origin or ``end`` (the end effector), shifted along the world y axis by its rank."""
    c, n = routing.shape
    pts_all = np.vstack([joints, end[None, :]])
    segs, owner = [], []
    for j in range(c):
        crossed = np.flatnonzero(routing[j] != 0.0)
        last = int(crossed.max()) if crossed.size else 0
        pts = pts_all[: last + 2] - np.array([0.0, (OFFSET + j * SPACING) * size, 0.0])
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            segs.append((a, b))
            owner.append(j)
    return np.array(segs, dtype=np.float32).reshape(-1, 2, 3), np.array(owner, dtype=int)


def tension_text(view: CableView, k: int) -> str:
    """The markdown table of the tensions at sample ``k`` with their bounds."""
    lines = ["| cable | tension [N] | bounds [N] | |", "|---|---|---|---|"]
    for j, name in enumerate(view.names):
        t, lo, hi = view.tensions[k, j], view.tension_min[j], view.tension_max[j]
        state = ("**slack**" if view.slack[k, j] else "below bound" if t < lo
                 else "**over bound**" if t > hi else "")
        hi_txt = "inf" if not math.isfinite(hi) else f"{hi:.4g}"
        lines.append(f"| {md_escape(name)} | {t:.4g} | {lo:.4g} .. {hi_txt} | {state} |")
    return "\n".join(lines)
