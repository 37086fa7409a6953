"""A named layout of a compiled law's parameter vector ``P`` or state vector ``X``.

A law declares its fields once, each sized in joints or as scalars::

    PARAMS = Layout(k3=N, varpi=N, alpha=N, k1_rate=1, epsilon=1)
    K3, VARPI, ALPHA, K1_RATE, EPSILON = PARAMS.slots

Each slot is a pair of integers ``(a, b)``: the field starts ``a·n + b`` values after the
layout's start (``n`` joints), so the offsets are plain integer tuples that numba compiles as
constants. Inside the law, :func:`joints` is the ``(n,)`` view of a per-joint field and
:func:`at` the index of a scalar; ``base`` is where the layout starts in the vector (after the
TDE block, for a TDE-based law)::

    k3 = joints(P, K3, n, base)          # P[base + 0·n + 0 : ... + n]
    eps = P[at(EPSILON, n, base)]        # P[base + 3n + 1]

In Python, :meth:`Layout.pack` builds the vector from named values (checking each size) and
:meth:`Layout.unpack` reads it back by name.
"""

from __future__ import annotations

from collections import namedtuple
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numba as nb
import numpy as np

from ..errors import ScenarioError

__all__ = ["Layout", "N", "at", "joints"]

#: The size of a per-joint field (one value per joint).
N = "n"


def _size(name: str, size: object) -> tuple[int, int]:
    """A field's size as (values per joint, scalars): ``N`` -> (1, 0), ``k`` -> (0, k),
    ``(a, b)`` -> (a, b)."""
    if size == N:
        return 1, 0
    if isinstance(size, int) and not isinstance(size, bool) and size >= 1:
        return 0, size
    if (isinstance(size, tuple) and len(size) == 2 and all(
            isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in size)
            and sum(size) >= 1):
        return size
    raise ScenarioError(f"a layout field is N (one value per joint), an integer >= 1 "
                        f"(scalars) or (per joint, scalars), got {size!r}", key=name,
                        value=size)


@dataclass(frozen=True, init=False)
class Layout:
    """Named fields laid end to end (see the module docstring).

    Attributes:
        names: The field names, in order.
        sizes: Per field, (values per joint, scalars).
        slots: Per field, its offset (a, b) = a·n + b from the layout's start: a namedtuple
            whose items numba reads as constants.
    """

    names: tuple[str, ...]
    sizes: tuple[tuple[int, int], ...]
    slots: tuple[tuple[int, int], ...] = field(repr=False)

    def __init__(self, **fields: object) -> None:
        sizes = tuple(_size(name, size) for name, size in fields.items())
        offsets, a, b = [], 0, 0
        for da, db in sizes:
            offsets.append((a, b))
            a, b = a + da, b + db
        slot_type = namedtuple("Slots", list(fields))  # noqa: PYI024 - the names are data
        object.__setattr__(self, "names", tuple(fields))
        object.__setattr__(self, "sizes", sizes)
        object.__setattr__(self, "slots", slot_type(*offsets))

    def size(self, n: int) -> int:
        """Length of the vector for ``n`` joints."""
        return sum(a * n + b for a, b in self.sizes)

    def offset(self, name: str, n: int) -> int:
        """Index where field ``name`` starts, for ``n`` joints."""
        a, b = getattr(self.slots, name)
        return a * n + b

    def pack(self, n: int, **values: Any) -> np.ndarray:
        """The vector from one value per field (a scalar field: a number; a per-joint one:
        ``(n,)`` values, or one number for every joint); float64."""
        missing = [k for k in self.names if k not in values]
        extra = [k for k in values if k not in self.names]
        if missing or extra:
            raise ScenarioError(f"layout fields {list(self.names)}: missing {missing}, "
                                f"unknown {extra}", key=(missing + extra)[0])
        out = np.empty(self.size(n))
        for name, (a, b) in zip(self.names, self.sizes, strict=True):
            o, m = self.offset(name, n), a * n + b
            v = np.asarray(values[name], dtype=float).ravel()
            if v.size == 1 and a:
                v = np.full(m, float(v[0]))
            if v.size != m:
                raise ScenarioError(f"field {name!r} takes {m} values, got {v.size}", key=name,
                                    value=v.tolist())
            out[o:o + m] = v
        return out

    def unpack(self, vector: np.ndarray, n: int) -> Mapping[str, np.ndarray | float]:
        """Field name -> its values in ``vector`` (a view; a one-value scalar field as a
        float)."""
        v = np.asarray(vector)
        if v.shape != (self.size(n),):
            raise ScenarioError(f"a vector of this layout has {self.size(n)} values for {n} "
                                f"joints, got shape {v.shape}", key="vector")
        out: dict[str, np.ndarray | float] = {}
        for name, (a, b) in zip(self.names, self.sizes, strict=True):
            o, m = self.offset(name, n), a * n + b
            out[name] = float(v[o]) if (a, b) == (0, 1) else v[o:o + m]
        return out


@nb.njit(cache=True, inline="always")
def at(slot, n, base=0):
    """Index of the field at ``slot`` (a :attr:`Layout.slots` item) for ``n`` joints, the
    layout starting at ``base``."""
    return base + slot[0] * n + slot[1]


@nb.njit(cache=True, inline="always")
def joints(V, slot, n, base=0):
    """The ``(n,)`` view of the per-joint field at ``slot`` of ``V``."""
    o = base + slot[0] * n + slot[1]
    return V[o:o + n]
