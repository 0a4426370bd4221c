"""Errors of the host-side drive protocols: one root, split by phase (STYLE.md habit 3).

``DriveError`` is the root. Configuration errors are ``ValueError``\\ s, bring-up
timeouts are ``TimeoutError``\\ s, so generic handlers still catch them.
"""

from __future__ import annotations


class DriveError(Exception):
    """Root of every error ``drivers`` raises on purpose."""


class DriveConfigError(DriveError, ValueError):
    """A joint or drive setting is out of its domain; the message names it."""


class BusLoadError(DriveConfigError):
    """The configuration would load the bus above the configured ceiling.

    :param load: the computed worst-case load, as a fraction of the bit rate.
    :param ceiling: the configured ceiling, as a fraction.
    :param detail: what was counted (drives, PDOs, period, bit rate).
    """

    def __init__(self, load: float, ceiling: float, detail: str) -> None:
        super().__init__(
            f"bus load {load * 100:.1f} % exceeds the ceiling {ceiling * 100:.1f} % ({detail})"
        )
        self.load = load
        self.ceiling = ceiling


class UnitError(DriveError, ValueError):
    """A value cannot be converted between SI and drive units (e.g. it is not finite)."""


class FrameError(DriveError, ValueError):
    """A cyclic frame cannot be decoded or encoded (wrong length, value out of range).

    The cyclic decoder raises nothing else; ``DriveGroup`` counts these and ignores the frame.
    """


class DriveStateError(DriveError, RuntimeError):
    """A method was called in a phase where it cannot work (e.g. cyclic use before bring-up)."""


class BringUpError(DriveError):
    """Bring-up of one drive failed at a named step.

    :param node: CANopen node id.
    :param step: the step, e.g. ``"check 0x1000 device type"``.
    :param detail: what went wrong, in a few words.
    :param message: the full text, when ``node N: step: detail`` does not read well.
    """

    def __init__(self, node: int, step: str, detail: str, message: str | None = None) -> None:
        super().__init__(message if message is not None else f"node {node}: {step}: {detail}")
        self.node = node
        self.step = step
        self.detail = detail


class BringUpTimeout(BringUpError, TimeoutError):
    """A bring-up step got no answer in time.

    ``str()`` reads ``node 2: no boot-up within 2.0 s`` when the step is the awaited
    thing itself, else ``node 2: no SDO response within 0.5 s (write 0x6060 modes of
    operation)``.

    :param node: CANopen node id.
    :param step: the step that timed out.
    :param seconds: the timeout that ran out, s.
    :param awaited: what was awaited, when it is not the step's own name.
    """

    def __init__(self, node: int, step: str, seconds: float, awaited: str | None = None) -> None:
        what = step if awaited is None else awaited
        where = "" if awaited is None else f" ({step})"
        detail = f"no {what} within {seconds} s{where}"
        super().__init__(node, step, detail, message=f"node {node}: {detail}")
        self.seconds = seconds


class MappingMismatchError(BringUpError):
    """The PDO mapping read back from a drive differs from the one written.

    :param node: CANopen node id.
    :param pdo: which PDO, e.g. ``"TPDO1"``.
    :param detail: the first difference, e.g. ``"entry 2: wrote 0x60640020, read 0x60640010"``.
    """

    def __init__(self, node: int, pdo: str, detail: str) -> None:
        super().__init__(node, f"verify {pdo} mapping", detail)
        self.pdo = pdo


class SdoAbortError(BringUpError):
    """A drive answered an SDO transfer of bring-up with an abort.

    :param node: CANopen node id.
    :param step: the step, e.g. ``"write 0x6072 max torque = 0xFFFF"``.
    :param detail: the abort as canopen words it.
    :param index: the object's index.
    :param subindex: its sub-index.
    :param code: the SDO abort code (CiA 301), e.g. ``0x06090031``.
    :param value: the value written, or ``None`` for a read.
    """

    def __init__(
        self,
        node: int,
        step: str,
        detail: str,
        *,
        index: int,
        subindex: int,
        code: int,
        value: int | None,
    ) -> None:
        super().__init__(node, step, detail)
        self.index = index
        self.subindex = subindex
        self.code = code
        self.value = value


class CommandError(DriveError, ValueError):
    """A command to the drives is malformed (e.g. the wrong number of joint torques)."""
