"""Exceptions of cdm_arm: one base class, each error carrying the data a user needs.

Errors from Pinocchio, the XML parser or the TOML parser are caught at the boundary and
re-raised as one of these, naming the file, joint or key and the offending value.
"""

from __future__ import annotations

from pathlib import Path


class CdmArmError(Exception):
    """Base class of every error raised by cdm_arm on purpose."""


def _prefixed(message: str, *parts: str | None) -> str:
    """``"a: b: message"`` from the parts that are given."""
    given = [p for p in parts if p is not None]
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


def read_toml(path: str | Path, what: str, error: type[ModelError] | type[ScenarioError]
              ) -> dict:
    """Parse a TOML file; an unreadable or malformed file raises ``error`` naming it."""
    import tomllib

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"cannot read {what} file ({exc.strerror})", source=path) from exc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"malformed TOML: {exc}", source=path) from exc
