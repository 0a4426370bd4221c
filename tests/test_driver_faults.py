"""Fault handling of one drive's cyclic state machine, frame by frame (no bus).

The same paths end to end on the simulated drives are in test_driver_bringup.py.
"""

from __future__ import annotations

import struct

import pytest

from drivers.cia402 import codec
from drivers.cia402.drive import Cia402Drive, Counters, Feedback, Health, HealthStatus, Phase
from drivers.cia402.settings import DriveSettings, JointConfig
from drivers.cia402.units import JointUnits
from drivers.events import Level

MS = 1_000_000
JOINT = JointConfig("left", 3, 131072, 100.0, 1, 0.0, 30.0)
ENABLED, FAULT, DISABLED, READY, SWITCHED_ON = 0x0237, 0x0218, 0x0250, 0x0231, 0x0233


class Events:
    def __init__(self) -> None:
        self.records: list[tuple[int, str, str]] = []

    def event(self, level: int, name: str, text: str) -> None:
        self.records.append((level, name, text))

    def texts(self, level: int | None = None) -> list[str]:
        return [t for lv, _, t in self.records if level is None or lv == level]


class Harness:
    def __init__(self, **settings: object) -> None:
        self.feedback = Feedback(1)
        self.counters = Counters()
        self.events = Events()
        self.stops: list[Health] = []
        self.settings = DriveSettings(**settings)  # type: ignore[arg-type]
        self.drive = Cia402Drive(
            0,
            JOINT,
            JointUnits(131072, 100.0, 1, 0.0, 1270),
            self.settings,
            self.feedback,
            self.counters,
            self.events,
            self.stops.append,
        )
        self.t = 0

    def cycle(self, statusword: int | None, torque: float = 12.7) -> tuple[int, int]:
        """One cycle: optional TPDO1, heartbeat, then the RPDO1 as (controlword, ‰)."""
        self.t += MS
        if statusword is not None:
            self.drive.on_tpdo1(struct.pack("<Hih", statusword, 0, 0), self.t)
        if self.t % (50 * MS) == MS:
            self.drive.on_heartbeat(b"\x05", self.t)
        data = self.drive.encode(torque, self.t)
        controlword, permille = codec.RPDO1.unpack_from(data)
        return controlword, permille


def test_enabled_drive_gets_0x0f_and_the_torque() -> None:
    h = Harness()
    assert h.cycle(ENABLED) == (0x000F, 100)
    assert h.drive.health(h.t).status is HealthStatus.OK


def test_first_cycle_without_feedback_sends_zero_torque() -> None:
    h = Harness()
    assert h.cycle(None) == (0x000F, 0)


def test_statusword_fault_with_safe_stop_zeroes_torque_and_stops() -> None:
    h = Harness(on_fault="safe_stop")
    h.cycle(ENABLED)
    assert h.cycle(FAULT) == (0x0002, 0)  # quick stop, zero torque
    health = h.drive.health(h.t)
    assert health.status is HealthStatus.STOP
    assert health.node == 3
    assert health.reason == "drive_fault"
    assert health.detail == "node 3: fault: statusword 0x0218 (fault)"
    assert len(h.stops) == 1
    assert h.counters.faults == 1


def test_emcy_zeroes_torque_at_once_and_is_named() -> None:
    h = Harness(on_fault="reset")
    h.cycle(ENABLED)
    h.drive.on_emcy(bytes([0x10, 0x23, 0x03, 0, 0, 0, 0, 0]), h.t)
    controlword, permille = h.cycle(ENABLED)
    assert permille == 0
    assert controlword == 0x0000
    assert any("EMCY 0x2310 continuous over-current" in t for t in h.events.texts(Level.ERROR))
    assert h.drive.health(h.t).status is HealthStatus.RECOVERING


def test_emcy_error_reset_is_not_a_fault() -> None:
    h = Harness()
    h.cycle(ENABLED)
    h.drive.on_emcy(bytes(8), h.t)
    assert h.cycle(ENABLED) == (0x000F, 100)
    assert h.counters.emcy == 1
    assert h.counters.faults == 0


def test_fault_reset_rising_edge_then_enable_sequence_one_step_per_cycle() -> None:
    h = Harness(on_fault="reset")
    h.cycle(ENABLED)
    words = [h.cycle(FAULT)]  # fault seen: 0x0000 in the same cycle
    words.append(h.cycle(FAULT))  # rising edge of bit 7
    words.append(h.cycle(FAULT))  # still in fault: hold 0x0080
    words.append(h.cycle(DISABLED))  # fault cleared: shutdown
    words.append(h.cycle(READY))  # switch on
    words.append(h.cycle(SWITCHED_ON))  # enable operation
    assert [cw for cw, _ in words] == [0x0000, 0x0080, 0x0080, 0x0006, 0x0007, 0x000F]
    assert all(permille == 0 for _, permille in words)
    assert h.drive.health(h.t).status is HealthStatus.RECOVERING
    assert h.cycle(ENABLED) == (0x000F, 100)  # re-enabled: torque again
    assert h.drive.phase is Phase.OPERATING
    assert h.drive.health(h.t).status is HealthStatus.OK
    assert h.counters.resets == 1
    infos = h.events.texts(Level.INFO)
    assert any("rising edge of bit 7" in t for t in infos)
    assert any("controlword 0x0006" in t for t in infos)
    assert any("controlword 0x0007" in t for t in infos)
    assert any("controlword 0x000F" in t for t in infos)
    assert any("re-enabled" in t for t in infos)


def test_fault_that_does_not_clear_exhausts_the_retries_then_stops() -> None:
    h = Harness(on_fault="reset", reset_retries=2, step_timeout_s=0.005)
    h.cycle(ENABLED)
    words = [h.cycle(FAULT)[0] for _ in range(40)]
    assert words.count(0x0000) >= 2
    assert h.counters.resets == 2
    health = h.drive.health(h.t)
    assert health.status is HealthStatus.STOP
    assert health.reason == "drive_fault_reset_failed"
    assert "not cleared after 2 fault reset(s)" in health.detail
    assert words[-1] == 0x0002


def test_fault_again_during_enabling_starts_the_next_attempt() -> None:
    h = Harness(on_fault="reset", reset_retries=3)
    h.cycle(ENABLED)
    h.cycle(FAULT)
    h.cycle(FAULT)
    h.cycle(DISABLED)
    assert h.cycle(FAULT)[0] == 0x0000  # new attempt begins with bit 7 low
    assert h.counters.resets == 2


def test_zero_retries_means_a_fault_stops() -> None:
    h = Harness(on_fault="reset", reset_retries=0)
    h.cycle(ENABLED)
    h.cycle(FAULT)
    assert h.drive.health(h.t).status is HealthStatus.STOP


def test_leaving_operation_enabled_without_fault_stops() -> None:
    h = Harness(on_fault="reset")
    h.cycle(ENABLED)
    assert h.cycle(SWITCHED_ON) == (0x0002, 0)
    health = h.drive.health(h.t)
    assert health.status is HealthStatus.STOP
    assert health.reason == "drive_disabled"
    assert "left 'operation enabled'" in health.detail


def test_voltage_loss_is_a_warning_not_a_stop() -> None:
    h = Harness()
    h.cycle(ENABLED)
    h.cycle(ENABLED & ~0x10)
    assert h.drive.health(h.t).status is HealthStatus.OK
    assert any("voltage lost" in t for t in h.events.texts(Level.WARN))
    h.cycle(ENABLED)
    assert any("voltage enabled again" in t for t in h.events.texts(Level.INFO))


def test_heartbeat_loss_stops_after_the_timeout() -> None:
    h = Harness(heartbeat_timeout_s=0.15)
    h.drive.health(0)
    h.drive.on_heartbeat(b"\x05", 10 * MS)
    assert h.drive.health(160 * MS).status is HealthStatus.OK
    health = h.drive.health(161 * MS)
    assert health.status is HealthStatus.STOP
    assert health.reason == "heartbeat_loss"
    assert "heartbeat lost" in health.detail


def test_no_heartbeat_at_all_stops_after_the_timeout_from_the_first_check() -> None:
    h = Harness(heartbeat_timeout_s=0.15)
    assert h.drive.health(1000 * MS).status is HealthStatus.OK
    assert h.drive.health(1151 * MS).status is HealthStatus.STOP


@pytest.mark.parametrize(("state", "word"), [(0x7F, "pre-operational"), (0x00, "boot-up")])
def test_nmt_state_change_stops(state: int, word: str) -> None:
    h = Harness()
    h.drive.on_heartbeat(bytes([state]), MS)
    health = h.drive.health(MS)
    assert health.status is HealthStatus.STOP
    assert health.reason == "nmt_state"
    assert word in health.detail


def test_clamp_fires_counts_and_logs_once_per_run() -> None:
    h = Harness()
    h.cycle(ENABLED)
    assert h.cycle(ENABLED, torque=45.0) == (0x000F, round(30.0 / 100 / 1.27 * 1000))
    assert h.cycle(ENABLED, torque=-45.0)[1] == -round(30.0 / 100 / 1.27 * 1000)
    h.cycle(ENABLED, torque=1.0)
    h.cycle(ENABLED, torque=31.0)
    assert h.counters.clamps == 3
    clamp_events = [t for t in h.events.texts(Level.ERROR) if "clamped" in t]
    assert len(clamp_events) == 2


def test_limit_itself_is_not_a_clamp() -> None:
    h = Harness()
    h.cycle(ENABLED)
    h.cycle(ENABLED, torque=30.0)
    h.cycle(ENABLED, torque=-30.0)
    assert h.counters.clamps == 0


def test_non_finite_torque_sends_zero_and_counts() -> None:
    h = Harness()
    h.cycle(ENABLED)
    assert h.cycle(ENABLED, torque=float("nan")) == (0x000F, 0)
    assert h.cycle(ENABLED, torque=float("inf")) == (0x000F, 0)
    assert h.counters.non_finite == 2
    assert len([t for t in h.events.texts(Level.ERROR) if "non-finite" in t]) == 1
