"""One colour per controller, for every picture of the project: the PNG figures
(:mod:`cdm_arm.runs.report`), the sweep plots and the web viewer (``viewer/``).

A controller of the package has its own colour; a labelled variant of one
(``[controllers.astmftsm_lpf]`` with ``type = "astmftsm"``, or a label that starts with the
controller's name and an underscore) has its controller's colour, drawn dashed; any other
label gets a colour of :data:`EXTRA_COLORS` chosen from the label itself (the same label has
the same colour in every figure and on every page).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

__all__ = ["CONTROLLER_COLORS", "EXTRA_COLORS", "Style", "style_of", "color_of"]

#: Colour of each controller of the package (matplotlib's tab10 red, blue, green).
CONTROLLER_COLORS: dict[str, str] = {
    "astmftsm": "#d62728",
    "nftsm": "#1f77b4",
    "tdc": "#2ca02c",
    "astmftsm_robust": "#9467bd",   # tab10 purple (issue 11)
}

#: Colours of other labels (tab10 without the controllers' colours).
EXTRA_COLORS: tuple[str, ...] = tuple(
    c for c in ("#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f")
    if c not in CONTROLLER_COLORS.values())


@dataclass(frozen=True)
class Style:
    """How a run is drawn.

    Attributes:
        color: Hex colour ``#rrggbb``.
        dashed: A labelled variant of a controller (drawn dashed, in its controller's colour).
    """

    color: str
    dashed: bool = False


def _base(label: str, controller: str | None) -> str | None:
    if label in CONTROLLER_COLORS:
        return label
    if controller in CONTROLLER_COLORS:
        return controller
    for name in sorted(CONTROLLER_COLORS, key=len, reverse=True):  # the longest name first
        if label.startswith(name + "_"):
            return name
    return None


def style_of(label: str, controller: str | None = None) -> Style:
    """The style of the run labelled ``label`` (``controller``: its controller type, when
    known)."""
    base = _base(label, controller)
    if base is not None:
        return Style(CONTROLLER_COLORS[base], dashed=base != label)
    return Style(EXTRA_COLORS[zlib.crc32(label.encode("utf-8")) % len(EXTRA_COLORS)])


def color_of(label: str, controller: str | None = None) -> str:
    """The colour of the run labelled ``label`` (see :func:`style_of`)."""
    return style_of(label, controller).color
