"""Files written whole or not at all, and JSON with unbounded numbers.

* :func:`atomic_write` / :func:`atomic_open`: every file is written to a temporary file in its
  folder and renamed into place: a reader sees the old file or the new one, never half of one;
  a symlink planted under the file's name is replaced, never written through.
* :func:`json_safe` / :func:`dumps`: unbounded values as strings (``inf`` -> ``"inf"``,
  ``-inf`` -> ``"-inf"``, NaN -> ``"nan"``: strict JSON has no such numbers);
  :func:`json_restore` turns them back into floats.

Output folders built on them (lock, manifest, partial marker) are :mod:`cdm_arm.outdir`.
"""

from __future__ import annotations

import json
import math
import os
import secrets
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from .errors import OutputError

__all__ = ["atomic_open", "atomic_write", "json_safe", "json_restore", "dumps"]

_NONFINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


# ---------------------------------------------------------------------- JSON
def json_safe(x: Any) -> Any:
    """``x`` with numpy scalars and arrays as Python values and non-finite floats as the
    strings ``"inf"``, ``"-inf"``, ``"nan"`` (valid strict JSON)."""
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    if isinstance(x, np.generic):
        return json_safe(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return x


def json_restore(x: Any, text_keys: Iterable[str] = ()) -> Any:
    """Inverse of :func:`json_safe` on the strings it writes, except under ``text_keys``
    (keys whose values are text, such as a scenario name that happens to be ``"inf"``)."""
    skip = frozenset(text_keys)
    if isinstance(x, dict):
        return {k: v if k in skip else json_restore(v, skip) for k, v in x.items()}
    if isinstance(x, list):
        return [json_restore(v, skip) for v in x]
    if isinstance(x, str) and x in _NONFINITE:
        return _NONFINITE[x]
    return x


def dumps(obj: Any, indent: int | None = 2) -> str:
    """Strict JSON of ``obj`` through :func:`json_safe` (never fails on inf or NaN)."""
    return json.dumps(json_safe(obj), indent=indent, allow_nan=False)


# ---------------------------------------------------------------------- files
def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


@contextmanager
def atomic_open(path: str | Path) -> Iterator[BinaryIO]:
    """A binary file to write ``path`` with: a temporary file in the same folder, renamed to
    ``path`` when the block ends without error (removed otherwise).

    The temporary file is created exclusively (``O_EXCL | O_NOFOLLOW``); the rename replaces
    whatever has the name (a planted symlink included) without following it. A full disk or
    any other failure raises :class:`OutputError` naming ``path`` and leaves the old file."""
    path = Path(path)
    folder = path.parent
    tmp_name = f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    try:
        dfd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write: folder {folder}: {exc.strerror}") from None
    try:
        try:
            fd = os.open(tmp_name, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644,
                         dir_fd=dfd)
        except OSError as exc:
            raise OutputError(f"{path}: cannot write: {exc.strerror}") from None
        try:
            with os.fdopen(fd, "wb") as fh:
                yield fh
            os.replace(tmp_name, path.name, src_dir_fd=dfd, dst_dir_fd=dfd)
        except BaseException as exc:
            try:
                os.unlink(tmp_name, dir_fd=dfd)
            except OSError:
                pass
            if isinstance(exc, OSError) and not isinstance(exc, OutputError):
                raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from None
            raise
    finally:
        os.close(dfd)


def atomic_write(path: str | Path, data: bytes | str) -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` atomically (see :func:`atomic_open`)."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    with atomic_open(path) as fh:
        fh.write(raw)
    return Path(path)
