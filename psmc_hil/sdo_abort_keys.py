"""SDO aborts of bring-up in the words of the configuration: which key set the value.

Bring-up writes objects whose values come from the configuration (max torque 0x6072 from
``joints[i].torque_limit``, the interpolation period 0x60C2 from ``loop.period``, the
heartbeat 0x1017 from ``drives.heartbeat_period``). When a drive refuses one, a bare
"SDO abort 0x06090031" names neither the key nor the value; :func:`explain_bringup_error`
gives ``joints[0].torque_limit = 30000 N·m is above what drive node 1 accepts (...)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from psmc_hil.config_model import Config


@dataclass(frozen=True)
class ConfigObject:
    """The configuration key an object's value is computed from.

    :param key: the key path; ``{joint}`` stands for the joint's index in ``joints``.
    :param unit: the unit the key is written in.
    :param value: the key's value in ``config`` for joint index ``joint``.
    :param raw_unit: the unit of the object's value on the bus.
    """

    key: str
    unit: str
    value: Callable[[Config, int], float]
    raw_unit: str = ""


CONFIG_OBJECTS: dict[int, ConfigObject] = {
    0x6072: ConfigObject(
        "joints[{joint}].torque_limit", "N·m", lambda c, j: c.joints[j].torque_limit, " ‰"
    ),
    0x60C2: ConfigObject("loop.period", "s", lambda c, j: c.loop.period),
    0x1017: ConfigObject(
        "drives.heartbeat_period", "s", lambda c, j: c.drives.heartbeat_period, " ms"
    ),
}
"""Object index → the key its value comes from (only objects written from the configuration)."""

_ABORT_WORDS = {
    0x06090030: "is outside what",
    0x06090031: "is above what",
    0x06090032: "is below what",
}
"""SDO abort codes (CiA 301) of a refused value → how the message says it."""


def explain_bringup_error(error: BaseException, config: Config) -> str:
    """``str(error)``, or for an SDO abort of an object written from the configuration the
    key, its value and unit, and the drive that refused it (with the raw abort after it)."""
    from drivers.errors import SdoAbortError

    if not isinstance(error, SdoAbortError) or error.value is None:
        return str(error)
    entry = CONFIG_OBJECTS.get(error.index)
    joint = next((i for i, j in enumerate(config.joints) if j.node_id == error.node), None)
    if entry is None or joint is None:
        return str(error)
    key = entry.key.format(joint=joint)
    words = _ABORT_WORDS.get(error.code, "is not what")
    return (
        f"{key} = {entry.value(config, joint):g} {entry.unit} {words} drive node {error.node} "
        f"accepts (0x{error.index:04X}:{error.subindex:02X} = {error.value}{entry.raw_unit}: "
        f"{error.detail})"
    )
