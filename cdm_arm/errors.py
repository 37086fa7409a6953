"""Exceptions of cdm_arm: one base class, each error carrying the data a user needs.

Errors from Pinocchio, the XML parser or the TOML parser are caught at the boundary and
re-raised as one of these, naming the file, joint or key and the offending value.
"""

from __future__ import annotations

from pathlib import Path

#: Exit codes of ``cdm-arm`` (one rule for run, compare and sweep; the highest over the runs
#: wins): every run kept its envelope; bad input (nothing run); a run left its envelope
#: (files written); a run diverged (partial result written). 1 is an internal error (a
#: traceback), 128 + signal an interruption.
EXIT_OK, EXIT_INPUT, EXIT_VIOLATION, EXIT_DIVERGED = 0, 2, 3, 4


class CdmArmError(Exception):
    """Base class of every error raised by cdm_arm on purpose."""


#: Longest part (a file, a joint or key name) of an error's prefix [characters].
PART_MAX = 120


def one_line(text: str, limit: int) -> str:
    """``text`` with control characters shown as escapes, cut to ``limit`` characters."""
    if any(ord(c) < 32 or 127 <= ord(c) < 160 for c in text):
        text = "".join(c if not (ord(c) < 32 or 127 <= ord(c) < 160)
                       else repr(c)[1:-1] for c in text)
    if len(text) > limit:
        text = f"{text[:limit - 30]}...{text[-10:]} ({len(text)} characters)"
    return text


def did_you_mean(word: object, choices: object) -> str:
    """``" (did you mean 'a' or 'b'?)"`` for the choices close to a mistyped ``word``
    (:func:`difflib.get_close_matches`, at most 3), else ``""``: appended to a message that
    refuses an unknown name."""
    import difflib

    if not isinstance(word, str):
        return ""
    close = difflib.get_close_matches(word, [str(c) for c in choices], n=3, cutoff=0.6)
    if not close:
        return ""
    quoted = [f"'{c}'" for c in close]
    return " (did you mean " + (quoted[0] if len(quoted) == 1 else
                                ", ".join(quoted[:-1]) + " or " + quoted[-1]) + "?)"


def _prefixed(message: str, *parts: str | None) -> str:
    """``"a: b: message"`` from the parts that are given, each on one line and shortened
    (a 5000-character joint name from a hostile file stays readable)."""
    given = [one_line(p, PART_MAX) for p in parts if p is not None]
    return ": ".join([*given, message])


class ModelError(CdmArmError, ValueError):
    """A robot model, transmission, state or torque is unusable.

    Attributes:
        source: File path or robot name the problem comes from, or ``None``.
        joint: Joint name concerned, or ``None``.
        field: Field name concerned (e.g. ``"cable_stiffness"``), or ``None``.
        value: The offending value, or ``None``.
    """

    def __init__(
        self,
        message: str,
        *,
        source: object = None,
        joint: str | None = None,
        field: str | None = None,
        value: object = None,
    ) -> None:
        super().__init__(_prefixed(
            message, None if source is None else f"{source}",
            None if joint is None else f"joint '{joint}'",
            None if field is None else f"field '{field}'",
        ))
        self.source = source
        self.joint = joint
        self.field = field
        self.value = value


class ScenarioError(CdmArmError, ValueError):
    """A scenario file or simulation input is invalid.

    Attributes:
        source: Scenario file path, or ``None`` for programmatic input.
        key: Dotted key path of the offending entry (e.g. ``"envelope.low.a"``), or ``None``.
        value: The offending value, or ``None``.
        reason: The message without the source and key prefix.
    """

    def __init__(
        self, message: str, *, source: object = None, key: str | None = None, value: object = None
    ) -> None:
        super().__init__(_prefixed(message, None if source is None else f"{source}",
                                   None if key is None else f"key '{key}'"))
        self.reason = message
        self.source = source
        self.key = key
        self.value = value


#: A state entry or torque larger than this in magnitude is treated as divergence
#: (:class:`SimulationDiverged`; the plant, the closed loop and the compiled kernels).
DIVERGENCE_LIMIT = 1e10


class SimulationDiverged(CdmArmError, RuntimeError):
    """The integrated state or a commanded torque became non-finite or absurdly large.

    Attributes:
        variable: Which quantity diverged (``"q"``, ``"dq"``, ``"theta"``, ``"dtheta"``,
            ``"tau_m"``...).
        joint: Name of the first joint where it happened.
        t: Simulated time [s] at which it was detected.
        step: Index of the control step, or ``None`` when raised by a bare plant step.
        value: The offending value.
    """

    def __init__(
        self, variable: str, joint: str, t: float, value: float, step: int | None = None
    ) -> None:
        where = f"t = {t:.6g} s" + (f" (step {step})" if step is not None else "")
        super().__init__(
            f"simulation diverged at {where}: {variable} of joint '{joint}' is {value!r}"
        )
        self.variable = variable
        self.joint = joint
        self.t = t
        self.step = step
        self.value = value
        self.partial_result: object = None


class StepSizeTooSmall(SimulationDiverged):
    """The plant's error control asked for a sub-step below its floor (``min_step``).

    A diverging or discontinuous right-hand side, or a tolerance too tight for double
    precision. A :class:`SimulationDiverged` (a run stops there and keeps its partial result).

    Attributes (besides :class:`SimulationDiverged`'s; ``variable`` is the state component with
    the largest scaled error estimate, ``value`` the sub-step size asked for [s]):
        h: The sub-step size the error control asked for [s].
        min_step: The floor [s].
    """

    def __init__(self, variable: str, joint: str, t: float, h: float, min_step: float,
                 step: int | None = None) -> None:
        super().__init__(variable, joint, t, h, step)
        where = f"t = {t:.6g} s" + (f" (step {step})" if step is not None else "")
        self.args = (
            f"simulation diverged at {where}: the integrator's error control needs a sub-step "
            f"of {h:.3g} s, below its floor min_step = {min_step:.3g} s (largest error "
            f"estimate: {variable} of joint '{joint}'); the state runs away, or the tolerance "
            f"(rtol, atol) is too tight",
        )
        self.h = h
        self.min_step = min_step


class EnvelopeViolation(CdmArmError):
    """The tracking error left its envelope: the barrier transform is no longer defined.

    Attributes:
        joint: Name of the joint.
        t: Time of the first violating sample [s].
        error: Tracking error e = q - q_d at that sample [rad].
        bound: The bound that was crossed: ``+Omega_H`` or ``-Omega_L`` [rad].
    """

    def __init__(self, joint: str, t: float, error: float, bound: float) -> None:
        super().__init__(
            f"tracking error of joint '{joint}' left its envelope at t = {t:.6g} s: "
            f"e = {error:.6g} rad, bound {bound:.6g} rad"
        )
        self.joint = joint
        self.t = t
        self.error = error
        self.bound = bound

    def as_dict(self) -> dict[str, object]:
        return {"joint": self.joint, "t": self.t, "error": self.error, "bound": self.bound}


def is_numeric(value: object) -> bool:
    """A number, or a (nested) list, tuple or array of numbers: no booleans, no strings
    (what ``numpy.asarray(value, dtype=float)`` may be given without an error of its own)."""
    import numbers

    import numpy as np

    if isinstance(value, bool | np.bool_):
        return False
    if isinstance(value, numbers.Real):
        return True
    if isinstance(value, list | tuple | np.ndarray):
        if isinstance(value, np.ndarray) and value.dtype.kind in "iuf":
            return True
        return all(is_numeric(v) for v in value)
    return False


#: Largest text input file read (scenario, transmission, sweep) [bytes].
MAX_INPUT_BYTES = 4 * 1024 * 1024
#: Deepest nesting of arrays / tables accepted in a TOML input.
MAX_TOML_DEPTH = 16


class OutputError(CdmArmError, OSError):
    """An output folder or file cannot be used or written (named, with the reason)."""


def describe_file_kind(mode: int) -> str:
    """``"a FIFO"``, ``"a directory"``... for a ``st_mode`` that is not a regular file."""
    import stat

    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def read_text_file(path: str | Path, what: str,
                   error: type[ModelError] | type[ScenarioError],
                   limit: int = MAX_INPUT_BYTES) -> str:
    """The UTF-8 text of a regular file of at most ``limit`` bytes.

    A missing file, a FIFO, a device, a directory, a file larger than ``limit`` or bytes that
    are not UTF-8 raise ``error`` naming the file; nothing blocks (a FIFO is opened
    non-blocking and refused) and nothing reads past ``limit``."""
    import os
    import stat

    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError as exc:
        raise error(f"{what} file not found", source=path) from exc
    except OSError as exc:
        raise error(f"cannot read {what} file ({exc.strerror})", source=path) from exc
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"cannot read {what} file: it is {describe_file_kind(st.st_mode)}, "
                        "not a regular file", source=path)
        if st.st_size > limit:
            raise error(f"{what} file too large ({st.st_size} bytes, at most {limit})",
                        source=path)
        chunks, size = [], 0
        while True:
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                break
            size += len(chunk)
            if size > limit:
                raise error(f"{what} file too large (more than {limit} bytes)", source=path)
            chunks.append(chunk)
    except OSError as exc:
        raise error(f"cannot read {what} file ({exc.strerror})", source=path) from exc
    finally:
        os.close(fd)
    data = b"".join(chunks)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"not UTF-8 text: byte 0x{data[exc.start]:02x} at offset {exc.start}",
                    source=path) from None


def _depth(value: object) -> int:
    """Nesting depth of lists / dicts (iterative: no recursion limit)."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict):
            stack.extend((x, d + 1) for x in v.values())
        elif isinstance(v, list):
            stack.extend((x, d + 1) for x in v)
        else:
            deepest = max(deepest, d)
            continue
        deepest = max(deepest, d + 1)
        if deepest > MAX_TOML_DEPTH:
            break
    return deepest


def read_toml(path: str | Path, what: str, error: type[ModelError] | type[ScenarioError]
              ) -> dict:
    """Parse a TOML file; an unreadable, oversized, non-UTF-8, malformed or too deeply nested
    file raises ``error`` naming it (see :func:`read_text_file`)."""
    import tomllib

    path = Path(path)
    text = read_text_file(path, what, error)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"malformed TOML: {exc}", source=path) from exc
    except RecursionError:
        raise error(f"malformed TOML: nested more than {MAX_TOML_DEPTH} levels deep",
                    source=path) from None
    if _depth(data) > MAX_TOML_DEPTH:
        raise error(f"nested more than {MAX_TOML_DEPTH} levels deep (arrays / tables)",
                    source=path)
    return data
