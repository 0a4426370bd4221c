"""Synthetic MCAP logs with known answers for the replay tests.

Written with the gateway's own ``McapLogger`` (same schema, chunking and
metadata as a real run), with every figure chosen so the expected summary can
be worked out by hand; the numbers are in :class:`Expected`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import can
import yaml

from psmc_hil.config import load_config
from psmc_hil.control import JointTorqueBox, Psmc, PsmcParams
from psmc_hil.cycle import PsmcCycle
from psmc_hil.kinematics import FiveBar
from psmc_hil.log.records import CycleRecord
from psmc_hil.log.schemas import CycleFlag, LogLevel
from psmc_hil.log.writer import McapLogger
from psmc_hil.watchdogs import WatchdogLimits, Watchdogs

REPO = Path(__file__).resolve().parent.parent
T_NS = 1_000_000
#: Log time of cycle 0 [ns].
BASE_NS = 1_000_000_000
CHANNEL = "rig0"
#: Frame offsets in a cycle [ns]: SYNC (tx), TPDO1 node 1 and 2 (rx), RPDO1 node 1 and 2 (tx).
OFFSETS_NS = (0, 100_000, 200_000, 400_000, 500_000)
#: Output-axis N·m per ‰: rated 3000 mN·m, gear 100, efficiency 1 → 0.3 N·m.
NM_PER_PERMILLE = 0.3
#: Position of node 1 at cycle 0: 5000 increments below the int32 wrap, +10 per cycle.
POS1_START = 2**31 - 5000
POS1_STEP = 10
DRIVES = {
    "node1.node_id": "1",
    "node1.name": "left",
    "node1.rated_torque_mNm": "3000",
    "node1.gear_ratio": "100.0",
    "node1.counts_per_rev": "131072",
    "node1.sign": "1",
    "node1.offset": "0.0",
    "node1.efficiency": "1.0",
    "node1.torque_limit": "30.0",
    "node2.node_id": "2",
    "node2.name": "right",
    "node2.rated_torque_mNm": "3000",
    "node2.gear_ratio": "100.0",
    "node2.counts_per_rev": "131072",
    "node2.sign": "-1",
    "node2.offset": "0.5",
    "node2.efficiency": "1.0",
    "node2.torque_limit": "30.0",
}


@dataclass(frozen=True)
class Expected:
    """The answers of :func:`write_pulse_log` (SI units)."""

    cycles: int = 3000
    duration: float = 3.0
    deadline_missed: int = 7
    cut_start: float = 1.0
    cut_end: float = 1.5
    error_at_end: float = 0.02
    overshoot: float = 0.003
    recovery_time: float = 0.3
    peak_speed: float = 0.5
    tracking: float = 2e-4
    rest: float = 2e-4
    kappa_min: float = 0.5
    kappa_saturated: float = 0.1
    kappa_mean: float = 0.95
    tau_max: tuple[float, float] = (25.0, 29.5)
    tau_cmd_max: tuple[float, float] = (24.9, 29.4)
    #: SYNC 55 + 2 TPDO1 (8 bytes) 2 × 135 + 2 RPDO1 (4 bytes) 2 × 95 bits per 1 ms at 1 Mbit/s.
    bus_peak: float = 0.515
    frames: int = 5 * 3000


def pulse_config() -> dict[str, object]:
    """The configuration logged with the pulse log (only what the analysis reads)."""
    return {
        "bus": {"interface": "virtual_bus", "channel": CHANNEL, "bitrate": 1_000_000},
        "loop": {"period": 0.001},
        "joints": [
            {"name": "left", "node_id": 1, "torque_limit": 30.0},
            {"name": "right", "node_id": 2, "torque_limit": 30.0},
        ],
        "trajectory": {"kind": "hold", "point": [0.0, 0.1]},
        "scenario": {"events": [{"kind": "power_cut", "start": 1.0, "end": 1.5}]},
    }


def _pulse_error(t: float) -> tuple[float, float]:
    """e = p_d − p of the pulse log: 0.2 mm in x normally; 20 mm in y during the cut,
    falling linearly to 0 over 0.2 s after it, 3 mm past the target for 0.1 s, then normal."""
    if t < 1.0 - 1e-9 or t >= 1.8 - 1e-9:
        return (2e-4, 0.0)
    if t < 1.5 - 1e-9:
        return (0.0, 0.02)
    if t < 1.7 - 1e-9:
        return (0.0, 0.02 * (1.0 - (t - 1.5) / 0.2))
    return (0.0, -0.003)


def _permille(tau: float, sign: int) -> int:
    return round(tau * sign / NM_PER_PERMILLE)


def write_pulse_log(path: Path, expected: Expected = Expected()) -> None:
    """A 3 s hold with a torque cut 1.0–1.5 s and a known error pulse (see :class:`Expected`)."""
    metadata = {
        "psmc_hil.config": {"yaml": yaml.safe_dump(pulse_config())},
        "psmc_hil.drives": DRIVES,
        "psmc_hil.run": {"version": "test", "clock": "simulated", "channel": CHANNEL},
    }
    rec = CycleRecord(2, 2)
    p_d = (0.0, 0.1)
    missed = {100, 200, 300, 400, 2500, 2600, 2700}
    with McapLogger(path, n=2, m=2, channel_name=CHANNEL, metadata=metadata) as log:
        log.event(LogLevel.INFO, "loop", "started", BASE_NS)
        log.event(LogLevel.WARN, "drive.1", "voltage lost", BASE_NS + 1000 * T_NS)
        log.event(LogLevel.ERROR, "drive.2", "undervoltage", BASE_NS + 1001 * T_NS)
        log.event(LogLevel.FATAL, "watchdog.test", "safe stop: test", BASE_NS + 2999 * T_NS)
        for k in range(expected.cycles):
            t = k * 1e-3
            t_k = BASE_NS + k * T_NS
            e = _pulse_error(t)
            cut = 1000 <= k < 1500
            tau = (25.0, -29.5) if k == 2000 else (10.0, -20.0)
            cmd = (0, 0) if cut else (_permille(tau[0], 1), _permille(tau[1], -1))
            pos = ((POS1_START + POS1_STEP * k + 2**31) % 2**32 - 2**31, 123456)
            actual = (0, 0) if cut else cmd
            rec.cycle = k
            rec.t = t
            rec.p_d = p_d
            rec.p = (p_d[0] - e[0], p_d[1] - e[1])
            rec.v = (0.5, 0.0) if k == 1750 else (0.0, 0.1) if 1500 <= k < 1700 else (0.0, 0.0)
            rec.v_d = (0.0, 0.0)
            rec.tau = rec.tau_star = tau
            rec.kappa = 0.5 if 2100 <= k < 2400 else 1.0
            rec.position_raw = pos
            rec.torque_cmd_raw = cmd
            rec.torque_actual_raw = actual
            rec.statusword = (0x0237, 0x0237)
            rec.lateness_ns = 1000 * (k % 10)
            rec.compute_ns = 20_000
            flags = CycleFlag.DRIVES_NOT_ENABLED if cut else 0
            if k in missed:
                flags |= CycleFlag.DEADLINE_MISSED
            if rec.kappa < 1.0:
                flags |= CycleFlag.SATURATED
            rec.flags = int(flags)
            log.state(rec, t_k)
            frames = [
                ("tx", can.Message(arbitration_id=0x80, dlc=0, is_extended_id=False)),
                ("rx", _tpdo(0x181, 0x0237, pos[0], actual[0])),
                ("rx", _tpdo(0x182, 0x0237, pos[1], actual[1])),
                ("tx", _rpdo(0x201, 0x000F, cmd[0])),
                ("tx", _rpdo(0x202, 0x000F, cmd[1])),
            ]
            for offset, (direction, msg) in zip(OFFSETS_NS, frames, strict=True):
                log.frame(direction, msg, t_k + offset)  # type: ignore[arg-type]


def _tpdo(cob_id: int, statusword: int, position: int, torque: int) -> can.Message:
    data = (
        statusword.to_bytes(2, "little")
        + position.to_bytes(4, "little", signed=True)
        + torque.to_bytes(2, "little", signed=True)
    )
    return can.Message(arbitration_id=cob_id, data=data, is_extended_id=False)


def _rpdo(cob_id: int, controlword: int, torque: int) -> can.Message:
    data = controlword.to_bytes(2, "little") + torque.to_bytes(2, "little", signed=True)
    return can.Message(arbitration_id=cob_id, data=data, is_extended_id=False)


@dataclass
class _Feedback:
    """One cycle's feedback for :class:`PsmcCycle` (the drivers' ``FeedbackSnapshot`` fields)."""

    q: tuple[float, ...]
    fresh: tuple[bool, ...] = (True, True)
    complete: bool = True
    voltage: bool = True
    statusword: tuple[int, ...] = (0x0237, 0x0237)
    position_raw: tuple[int, ...] = (0, 0)
    torque_actual_raw: tuple[int, ...] = (0, 0)


class _Circle:
    """p_d(t): a 10 mm circle at 1 Hz around (0, 0.46) m."""

    def position(self, t: float) -> tuple[float, float]:
        return (0.01 * math.sin(2 * math.pi * t), 0.46 + 0.01 * math.cos(2 * math.pi * t))


def write_law_log(
    path: Path, cycles: int = 1200, idle: tuple[int, int] = (400, 600), tamper: int | None = None
) -> None:
    """A log whose outputs come from the gateway's own update step (``PsmcCycle``) on
    ``configs/virtual.yaml`` (setting D with the joint-torque limit): the drives are not
    enabled during ``idle`` (outputs zero, state held, the law restarts after it).
    ``tamper``: the cycle whose logged f[0] is changed by 1e-6 N, for the failing case.
    """
    config = load_config(REPO / "configs" / "virtual.yaml")
    c = config.controller
    law = Psmc(
        PsmcParams(K=c.K, B=c.B, L=c.L, H=c.H, T=config.loop.period),
        JointTorqueBox([j.torque_limit for j in config.joints]),
        2,
    )
    kin = FiveBar(config.robot.geometry)
    q0 = kin.inverse((0.0, 0.46))
    metadata = {
        "psmc_hil.config": {"yaml": config.resolved_yaml()},
        "psmc_hil.run": {"version": "test", "clock": "simulated", "channel": CHANNEL},
    }
    rec = CycleRecord(2, 2)
    limits = WatchdogLimits(
        feedback_missing_cycles=3, max_joint_step=(1.0, 1.0), overrun_streak=3,
        singularity_min=1e-6,
    )
    cycle = PsmcCycle(law, kin, _Circle(), Watchdogs(limits), ("left", "right"), rec, 0.0, 1e-3)
    with McapLogger(path, n=2, m=2, channel_name=CHANNEL, metadata=metadata) as log:
        for k in range(cycles):
            t = k * 1e-3
            q = (q0[0] + 0.02 * math.sin(3.0 * t), q0[1] - 0.015 * math.sin(2.0 * t + 0.3))
            trip = cycle.update(k, _Feedback(q), not idle[0] <= k < idle[1], BASE_NS + k * T_NS)
            assert trip is None, trip
            if k == tamper:
                rec.f = (rec.f[0] + 1e-6, rec.f[1])
            log.state(rec, BASE_NS + k * T_NS)
