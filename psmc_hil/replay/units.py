"""Raw CAN frames back to physical units, from the MCAP metadata alone.

A log carries the drives' constants in its ``psmc_hil.drives`` metadata record
(keys ``node<N>.<name>``: ``rated_torque_mNm``, ``gear_ratio``,
``counts_per_rev``, ``sign``, ``offset``, ``efficiency``, ``torque_limit``), so
the raw TPDO1/RPDO1 frames replay without the configuration files:

- TPDO1 (COB-ID 0x180 + node, 8 bytes): statusword u16, position actual i32
  (motor encoder increments), torque actual i16 (‰ of the rated motor torque);
- RPDO1 (COB-ID 0x200 + node, 4 bytes): controlword u16, target torque i16 (‰)

(layouts and COB-IDs from :mod:`cia402.objects`). Conversions (the inverse of what
``drivers.cia402.units.JointUnits`` encodes, with the factors of :mod:`cia402.units`):

- joint angle at the output axis [rad]:
  ``q = sign · 2π · increments / (counts_per_rev · gear_ratio) + offset``,
  with the int32 position unwrapped so the angle stays continuous across a wrap;
- joint torque at the output axis [N·m]:
  ``τ = ‰ / (sign · 10⁶ / (gear_ratio · efficiency · rated_torque_mNm))``
  (‰/1000 of the rated motor torque in N·m, through the gear), computed in the
  same order as the driver so the values agree to the last bit.

Vectorised with numpy; off the hot path.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from cia402 import objects, units
from psmc_hil.errors import HilError

#: Frames as the reader gives them: a structured array or a mapping of arrays.
Frames = Any

#: Metadata record that holds the drives' constants.
DRIVES_RECORD = "psmc_hil.drives"

_KEY = re.compile(r"^node(\d+)\.(\w+)$")
_REQUIRED = ("rated_torque_mNm", "gear_ratio", "counts_per_rev")


def _pdo_dtype(names: tuple[str, ...], entries: tuple[objects.ODVar, ...]) -> np.dtype[Any]:
    """The PDO's mapped objects as named numpy fields (their ``struct`` formats)."""
    return np.dtype([(name, entry.fmt) for name, entry in zip(names, entries, strict=True)])


_TPDO1_DTYPE = _pdo_dtype(("statusword", "position", "torque"), objects.TPDO1_ENTRIES)
_RPDO1_DTYPE = _pdo_dtype(("controlword", "torque"), objects.RPDO1_ENTRIES)


class UnitsError(HilError, ValueError):
    """The drives metadata is missing or malformed; the message names the key."""


@dataclass(frozen=True)
class DriveConstants:
    """One drive's unit constants, as logged in ``psmc_hil.drives``.

    :param node_id: CANopen node id (1..127).
    :param rated_torque_mNm: rated motor torque 0x6076 [mN·m].
    :param gear_ratio: motor revolutions per output revolution [-].
    :param counts_per_rev: encoder increments per motor revolution [-].
    :param sign: +1 or -1, direction of the output axis.
    :param offset: output-axis angle at zero increments [rad].
    :param efficiency: gear efficiency in (0, 1] [-].
    :param torque_limit: output-axis torque limit of eq. 30 [N·m], NaN if not logged.
    """

    node_id: int
    rated_torque_mNm: float
    gear_ratio: float
    counts_per_rev: int
    sign: int = 1
    offset: float = 0.0
    efficiency: float = 1.0
    torque_limit: float = math.nan

    @property
    def rad_per_count(self) -> float:
        """Output-axis angle of one increment [rad], sign included."""
        return units.rad_per_count(self.counts_per_rev, self.gear_ratio, self.sign)

    @property
    def permille_per_nm(self) -> float:
        """‰ of rated motor torque per N·m at the output axis, sign included."""
        return units.permille_per_nm(
            self.gear_ratio, self.efficiency, self.rated_torque_mNm, self.sign
        )

    def angle(self, increments: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Output-axis joint angles [rad] from a time series of raw positions.

        :param increments: position actual 0x6064 samples, in time order (int32 wire values).
        :returns: the angles, unwrapped across int32 wraparound.
        """
        raw = np.asarray(increments, dtype=np.int64)
        if raw.size == 0:
            return np.zeros(0)
        steps = np.diff(raw)
        steps = (steps + 2**31) % 2**32 - 2**31
        unwrapped = raw[0] + np.concatenate(([0], np.cumsum(steps)))
        return unwrapped.astype(np.float64) * self.rad_per_count + self.offset

    def torque(self, permille: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Output-axis torques [N·m] from raw torque values [‰ of rated motor torque]."""
        return np.asarray(permille, dtype=np.float64) / self.permille_per_nm


def drive_constants(metadata: Mapping[str, Mapping[str, str]]) -> list[DriveConstants]:
    """Parse the ``psmc_hil.drives`` metadata record.

    :param metadata: the log's metadata records, ``{record name: {key: value}}``.
    :returns: one entry per node, in ascending node id.
    :raises UnitsError: the record is absent, a required key is missing or a value
        is not a number.
    """
    record = metadata.get(DRIVES_RECORD)
    if not record:
        raise UnitsError(f"the log has no {DRIVES_RECORD} metadata record")
    per_node: dict[int, dict[str, str]] = {}
    for key, value in record.items():
        match = _KEY.match(key)
        if match:
            per_node.setdefault(int(match.group(1)), {})[match.group(2)] = value
    if not per_node:
        raise UnitsError(f"{DRIVES_RECORD}: no node<N>.<name> keys")
    return [_constants(node, fields) for node, fields in sorted(per_node.items())]


def _constants(node: int, fields: Mapping[str, str]) -> DriveConstants:
    for name in _REQUIRED:
        if name not in fields:
            raise UnitsError(f"{DRIVES_RECORD}: node{node}.{name} is missing")

    def number(name: str, default: float) -> float:
        text = fields.get(name)
        if text is None:
            return default
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not math.isfinite(value):
            raise UnitsError(f"{DRIVES_RECORD}: node{node}.{name} is not a number: {text!r}")
        return value

    sign = number("sign", 1.0)
    if sign not in (1.0, -1.0):
        raise UnitsError(f"{DRIVES_RECORD}: node{node}.sign must be 1 or -1, got {sign:g}")
    counts = number("counts_per_rev", 0.0)
    if counts <= 0 or counts != int(counts):
        raise UnitsError(f"{DRIVES_RECORD}: node{node}.counts_per_rev must be a positive integer")
    gear = number("gear_ratio", 0.0)
    if not gear > 0:
        raise UnitsError(f"{DRIVES_RECORD}: node{node}.gear_ratio must be > 0")
    rated = number("rated_torque_mNm", 0.0)
    efficiency = number("efficiency", 1.0)
    if not rated > 0 or not 0 < efficiency <= 1:
        raise UnitsError(
            f"{DRIVES_RECORD}: node{node}: rated_torque_mNm must be > 0 and efficiency in (0, 1]"
        )
    return DriveConstants(
        node_id=node,
        rated_torque_mNm=rated,
        gear_ratio=gear,
        counts_per_rev=int(counts),
        sign=int(sign),
        offset=number("offset", 0.0),
        efficiency=efficiency,
        torque_limit=number("torque_limit", math.nan),
    )


@dataclass(frozen=True)
class JointSeries:
    """One joint's decoded feedback and commands.

    :param node_id: CANopen node id.
    :param t_fb_ns: times of the TPDO1 frames [ns].
    :param statusword: statusword 0x6041 per TPDO1.
    :param q: output-axis angle per TPDO1 [rad].
    :param tau_actual: output-axis torque actual per TPDO1 [N·m].
    :param t_cmd_ns: times of the RPDO1 frames [ns].
    :param controlword: controlword 0x6040 per RPDO1.
    :param tau_cmd: output-axis commanded torque per RPDO1 [N·m].
    """

    node_id: int
    t_fb_ns: npt.NDArray[np.int64]
    statusword: npt.NDArray[np.uint16]
    q: npt.NDArray[np.float64]
    tau_actual: npt.NDArray[np.float64]
    t_cmd_ns: npt.NDArray[np.int64]
    controlword: npt.NDArray[np.uint16]
    tau_cmd: npt.NDArray[np.float64]


def decode_joints(
    frames_rx: Frames, frames_tx: Frames, constants: list[DriveConstants]
) -> list[JointSeries]:
    """Decode every joint's TPDO1 (received) and RPDO1 (sent) frames.

    Frames with another length, RTR or error frames, and extended ids are not
    PDOs and are left out (the gateway's own decoder ignores them too).

    :param frames_rx: received frames: fields ``t_ns``, ``id``, ``is_rtr``,
        ``is_extended``, ``is_error``, ``dlc`` (N) and ``data`` (N×8 bytes), as a
        structured array or a mapping of arrays.
    :param frames_tx: sent frames, same layout.
    :param constants: the drives, in the order wanted for the result.
    :returns: one :class:`JointSeries` per drive, in the order of ``constants``.
    """
    result = []
    for c in constants:
        t_fb, fb = _pdo(frames_rx, objects.COB_TPDO1 + c.node_id, 8)
        t_cmd, cmd = _pdo(frames_tx, objects.COB_RPDO1 + c.node_id, 4)
        tp = fb.view(_TPDO1_DTYPE).reshape(-1)
        rp = np.ascontiguousarray(cmd[:, :4]).view(_RPDO1_DTYPE).reshape(-1)
        result.append(
            JointSeries(
                node_id=c.node_id,
                t_fb_ns=t_fb,
                statusword=tp["statusword"].astype(np.uint16),
                q=c.angle(tp["position"]),
                tau_actual=c.torque(tp["torque"]),
                t_cmd_ns=t_cmd,
                controlword=rp["controlword"].astype(np.uint16),
                tau_cmd=c.torque(rp["torque"]),
            )
        )
    return result


def _pdo(
    frames: Frames, cob_id: int, dlc: int
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.uint8]]:
    """Times [ns] and N×8 payloads of the data frames with this COB-ID and length."""
    mask = (
        (np.asarray(frames["id"]) == cob_id)
        & (np.asarray(frames["dlc"]) == dlc)
        & ~np.asarray(frames["is_rtr"], dtype=bool)
        & ~np.asarray(frames["is_error"], dtype=bool)
        & ~np.asarray(frames["is_extended"], dtype=bool)
    )
    t_ns = np.asarray(frames["t_ns"], dtype=np.int64)[mask]
    data = np.ascontiguousarray(np.asarray(frames["data"], dtype=np.uint8)[mask].reshape(-1, 8))
    return t_ns, data
