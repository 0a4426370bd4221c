"""The driver end to end against the simulated CiA 402 drives on the in-process virtual bus.

Lockstep: bring-up moves simulated time only through its SDO frame chains; the cycle
helper sends SYNC, advances 0.7 ms, drains the bus, writes the torques and advances to
the next period, as the gateway loop does.
"""

from __future__ import annotations

import itertools
import math
import struct
from collections.abc import Iterator, Sequence
from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cia402.objects import NmtState, State
from drivers.cia402 import DriveGroup, DriveSettings, HealthStatus, JointConfig
from drivers.errors import (
    BringUpError,
    BringUpTimeout,
    BusLoadError,
    CommandError,
    DriveStateError,
    MappingMismatchError,
)
from drivers.events import Level
from psmc_hil.clock import SimulatedClock
from virtual_bus.bus import VirtualBus
from virtual_bus.drive import SimDrive
from virtual_bus.drive_faults import DriveFault, Overtemperature, PowerCut, PowerCutMode, Silent
from virtual_bus.medium import Medium
from virtual_bus.port import Port
from virtual_bus.spec import DEFAULT_EDS, DriveSpec

MS = 1_000_000
PERIOD_NS = MS
CPR = 131072
GEAR = 100.0
RATED = 0.64  # N·m, the simulated drive's 0x6076
LIMIT = 30.0  # N·m at the output
DISABLED = {State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON, State.FAULT}
_names = itertools.count()


class Events:
    def __init__(self) -> None:
        self.records: list[tuple[int, str, str]] = []

    def event(self, level: int, name: str, text: str) -> None:
        self.records.append((level, name, text))

    def texts(self, level: int | None = None, name: str | None = None) -> list[str]:
        return [
            t
            for lv, n, t in self.records
            if (level is None or lv == level) and (name is None or n == name)
        ]


class FakePlant:
    """Joints of unit inertia with explicit Euler steps; the torque acts at once."""

    def __init__(self, n: int) -> None:
        self.q = [0.0] * n
        self.qd = [0.0] * n
        self.tau = [0.0] * n
        self.t_ns = 0

    def advance_to(self, t_ns: int) -> None:
        dt = (t_ns - self.t_ns) / 1e9
        if dt > 0:
            for i in range(len(self.q)):
                self.q[i] += self.qd[i] * dt
                self.qd[i] += self.tau[i] * dt * 1e-3
            self.t_ns = t_ns

    def joint_position(self, i: int) -> float:
        return self.q[i]

    def joint_velocity(self, i: int) -> float:
        return self.qd[i]

    def set_joint_torque(self, i: int, tau: float) -> None:
        self.tau[i] = tau

    def applied_torque(self, i: int) -> float:
        return self.tau[i]


class Interceptor:
    """Sits between the medium and one drive; can make it misbehave on chosen SDO requests.

    :param drop: (index, subindex) requests the drive never sees (no response: a timeout).
    :param ack_only: downloads acknowledged without reaching the drive (a rogue mapping).
    :param fake_upload: uploads answered with this value instead of the drive's.
    """

    def __init__(
        self,
        drive: SimDrive,
        drop: set[tuple[int, int]] | None = None,
        ack_only: set[tuple[int, int]] | None = None,
        fake_upload: dict[tuple[int, int], int] | None = None,
    ) -> None:
        self.drive = drive
        self.drop = drop or set()
        self.ack_only = ack_only or set()
        self.fake_upload = fake_upload or {}
        self.port: Port | None = None

    def on_frame(self, msg: can.Message) -> None:
        node = self.drive.node_id
        if msg.arbitration_id == 0x600 + node and len(msg.data) == 8:
            command, index, sub = struct.unpack_from("<BHB", msg.data)
            key = (index, sub)
            if key in self.drop:
                return
            if command & 0xE0 == 0x20 and key in self.ack_only:
                self._reply(struct.pack("<BHB4x", 0x60, index, sub))
                return
            if command & 0xE0 == 0x40 and key in self.fake_upload:
                value = self.fake_upload[key]
                self._reply(struct.pack("<BHBI", 0x43, index, sub, value))
                return
        self.drive.on_frame(msg)

    def _reply(self, data: bytes) -> None:
        assert self.port is not None
        self.port.send(
            can.Message(arbitration_id=0x580 + self.drive.node_id, data=data, is_extended_id=False)
        )


def joints(n: int = 2) -> list[JointConfig]:
    return [
        JointConfig(f"j{i}", i + 1, CPR, GEAR, 1 if i % 2 == 0 else -1, 0.1 * i, LIMIT)
        for i in range(n)
    ]


FAST = {
    "sdo_timeout_s": 0.05,
    "bootup_timeout_s": 0.1,
    "step_timeout_s": 0.05,
}


NO_WATCHDOGS = {"sync_timeout": 0.0, "command_timeout": 0.0}


class SimRig:
    """Simulated drives + a fake plant on a lockstep medium, and the host's DriveGroup."""

    def __init__(
        self,
        n: int = 2,
        faults: Sequence[DriveFault] = (),
        interceptors: dict[int, dict[str, object]] | None = None,
        drive_options: dict[str, float] | None = None,
        **settings: object,
    ) -> None:
        self.medium = Medium(name=f"h5-{next(_names)}")
        self.plant = FakePlant(n)
        self.drives = [
            SimDrive(
                DriveSpec(
                    node_id=j.node_id,
                    joint=i,
                    counts_per_rev=CPR,
                    gear_ratio=GEAR,
                    sign=j.sign,
                    offset=j.offset,
                    rated_torque=RATED,
                    **(drive_options or {}),  # type: ignore[arg-type]
                ),
                self.plant,
                faults,
            )
            for i, j in enumerate(joints(n))
        ]
        for i, drive in enumerate(self.drives):
            options = (interceptors or {}).get(i)
            if options is None:
                port = Port(self.medium, drive.on_frame, name=f"drive{i}")
            else:
                wrapper = Interceptor(drive, **options)  # type: ignore[arg-type]
                port = Port(self.medium, wrapper.on_frame, name=f"drive{i}")
                wrapper.port = port
            drive.start(port)
        self.medium.advance_to(1)
        self.bus = VirtualBus(channel=self.medium.name, medium=self.medium)
        self.events = Events()
        self.settings = DriveSettings(**{**FAST, **settings})  # type: ignore[arg-type]
        self.group = DriveGroup(
            self.bus, joints(n), self.settings, self.events, SimulatedClock(self.medium)
        )

    def start_scenario(self) -> None:
        """Scenario time 0 is now (fault windows count from here)."""
        for drive in self.drives:
            drive.start_scenario(self.medium.now_ns())

    def cycle(self, tau: Sequence[float]) -> HealthStatus:
        """One gateway cycle; returns the health after writing the torques."""
        group = self.group
        t = self.medium.now_ns()
        group.begin_cycle()
        self.bus.send(group.sync_message)
        self.medium.advance_to(t + 700_000)
        while (msg := self.bus.recv(0)) is not None:
            group.on_frame(msg, round(msg.timestamp * 1e9))
        group.write_torques(tau, t)
        status = group.health(t).status
        self.medium.advance_to(t + PERIOD_NS)
        return status

    def run(self, cycles: int, tau: Sequence[float] = (0.0, 0.0)) -> list[HealthStatus]:
        return [self.cycle(tau) for _ in range(cycles)]

    def close(self) -> None:
        self.bus.shutdown()
        self.medium.close()


@pytest.fixture
def rig() -> Iterator[SimRig]:
    r = SimRig()
    yield r
    r.close()


def make_rig(**kwargs: object) -> SimRig:
    return SimRig(**kwargs)  # type: ignore[arg-type]


# --- bring-up ------------------------------------------------------------------------
def test_bring_up_end_to_end(rig: SimRig) -> None:
    rig.group.bring_up()
    for drive in rig.drives:
        assert drive.state is State.OPERATION_ENABLED
        assert drive.nmt_state == NmtState.OPERATIONAL
    assert can.Notifier.find_instances(rig.bus) == ()  # the notifier is gone, the bus is not
    texts = rig.events.texts(Level.INFO, "cia402.node2")
    for step in (
        "NMT reset communication",
        "boot-up received",
        "device type 0x00020192 (CiA 402)",
        "modes of operation = 10",
        "TPDO1 mapping verified",
        "RPDO1 mapping verified",
        "motor rated torque 640 mN·m",
        "max torque",
        "interpolation period 1e-3 s",
        "heartbeat producer 50 ms",
        "NMT start",
        "operation enabled",
    ):
        assert any(t.startswith(step) for t in texts), step
    constants = rig.group.constants()
    assert [c["node_id"] for c in constants] == [1, 2]
    assert constants[0]["rated_torque_mNm"] == 640
    assert constants[1]["sign"] == -1


def test_bring_up_with_a_vendor_eds() -> None:
    rig = make_rig(eds_path=str(DEFAULT_EDS))
    try:
        rig.group.bring_up()
        assert all(d.state is State.OPERATION_ENABLED for d in rig.drives)
        assert rig.run(5, (1.0, 1.0)) == [HealthStatus.OK] * 5
    finally:
        rig.close()


# canopen's EDS reader calls the deprecated Logger.warn on a file without DeviceInfo
@pytest.mark.filterwarnings("ignore:The 'warn' method is deprecated:DeprecationWarning")
def test_unreadable_vendor_eds_is_refused_when_the_group_is_built(tmp_path: Path) -> None:
    bad = tmp_path / "vendor.eds"
    bad.write_text("[1000]\nDataType=banana\n")
    rig = make_rig()
    try:
        with pytest.raises(BringUpError, match="load EDS"):
            DriveGroup(rig.bus, joints(), DriveSettings(eds_path=str(bad)), rig.events)
        with pytest.raises(BringUpError, match="load EDS"):
            DriveGroup(
                rig.bus, joints(), DriveSettings(eds_path=str(tmp_path / "none.eds")), rig.events
            )
    finally:
        rig.close()


def test_cyclic_torque_reaches_the_plant_and_feedback_returns(rig: SimRig) -> None:
    rig.group.bring_up()
    statuses = rig.run(30, (5.0, -3.0))
    assert statuses == [HealthStatus.OK] * 30
    assert rig.group.feedback_complete
    assert all(sw & 0x6F == 0x27 for sw in rig.group.statusword)  # operation enabled
    # one ‰ of 0.64 N·m through a gear of 100 is 0.064 N·m
    assert rig.plant.tau == pytest.approx([5.0, -3.0], abs=0.033)
    # 5 N·m / (100 · 0.64 N·m) = 78 ‰; joint 2 has sign −1
    assert rig.group.torque_cmd_raw == [78, 47]
    assert rig.group.controlword == [0x000F, 0x000F]
    assert all(math.isfinite(q) for q in rig.group.q)
    rig.plant.q = [0.25, -0.5]
    rig.run(3)
    assert rig.group.q == pytest.approx([0.25, -0.5], abs=1e-4)
    assert rig.group.counters["clamps"] == 0


def test_final_clamp_limits_what_reaches_the_drive(rig: SimRig) -> None:
    rig.group.bring_up()
    rig.run(5, (45.0, -45.0))
    # At most the limit (eq. 30), and within one ‰ step (0.064 N·m here) below it.
    for sent, limit in zip(rig.plant.tau, (LIMIT, -LIMIT), strict=True):
        assert abs(sent) <= LIMIT
        assert abs(sent - limit) < 0.065
    assert rig.group.counters["clamps"] == 10
    assert len([t for t in rig.events.texts(Level.ERROR) if "clamped" in t]) == 2


def test_remapping_mismatch_is_refused() -> None:
    # node 2 acknowledges its TPDO1 entry 2 but keeps (and reports) another object
    rogue = {1: {"ack_only": {(0x1A00, 2)}, "fake_upload": {(0x1A00, 2): 0x606C0020}}}
    rig = make_rig(interceptors=rogue)
    try:
        with pytest.raises(MappingMismatchError) as info:
            rig.group.bring_up()
        assert info.value.node == 2
        assert info.value.pdo == "TPDO1"
        assert "entry 2: wrote 0x60640020, read 0x606C0020" in str(info.value)
        assert all(d.state not in (State.OPERATION_ENABLED,) for d in rig.drives)
    finally:
        rig.close()


@pytest.mark.parametrize(
    ("value", "match"),
    [
        ({(0x1000, 0): 0x00020191}, "device profile 401, not 402"),
        ({(0x6502, 0): 0x00000080}, "cyclic synchronous torque"),
        ({(0x6076, 0): 0}, "rated torque is 0"),
    ],
)
def test_failed_checks_are_refused(value: dict[tuple[int, int], int], match: str) -> None:
    rig = make_rig(interceptors={0: {"fake_upload": value}})
    try:
        with pytest.raises(BringUpError, match=match) as info:
            rig.group.bring_up()
        assert info.value.node == 1
    finally:
        rig.close()


def test_no_boot_up_times_out_naming_the_node() -> None:
    rig = make_rig(faults=[Silent(0.0, 1000.0, joint=1)])
    rig.start_scenario()
    rig.medium.advance_to(rig.medium.now_ns() + 1)
    try:
        with pytest.raises(BringUpTimeout) as info:
            rig.group.bring_up()
        assert str(info.value) == "node 2: no boot-up within 0.1 s"
        assert isinstance(info.value, TimeoutError)
    finally:
        rig.close()


SDO_STEPS = [
    ((0x1000, 0), "read 0x1000 device type"),
    ((0x6502, 0), "read 0x6502 supported drive modes"),
    ((0x6060, 0), "write 0x6060 modes of operation"),
    ((0x6061, 0), "read 0x6061 modes of operation display"),
    ((0x1400, 1), "RPDO1 COB-ID"),
    ((0x1400, 2), "RPDO1 transmission type"),
    ((0x1600, 0), "RPDO1 mapped objects"),
    ((0x1600, 1), "RPDO1 mapping 1"),
    ((0x1800, 1), "TPDO1 COB-ID"),
    ((0x1A00, 3), "TPDO1 mapping 3"),
    ((0x1801, 1), "TPDO2 COB-ID"),
    ((0x6076, 0), "read 0x6076 motor rated torque"),
    ((0x6072, 0), "write 0x6072 max torque"),
    ((0x60C2, 1), "write 0x60C2:01 interpolation time period value"),
    ((0x60C2, 2), "write 0x60C2:02 interpolation time index"),
    ((0x1017, 0), "write 0x1017 producer heartbeat time"),
    ((0x6071, 0), "write 0x6071 target torque"),
    ((0x6041, 0), "read 0x6041 statusword"),
    ((0x6040, 0), "write 0x6040 controlword"),
]


@pytest.mark.parametrize(("key", "step"), SDO_STEPS, ids=[s for _, s in SDO_STEPS])
def test_sdo_timeout_on_each_step_names_node_and_step(key: tuple[int, int], step: str) -> None:
    rig = make_rig(interceptors={1: {"drop": {key}}})
    try:
        with pytest.raises(BringUpTimeout) as info:
            rig.group.bring_up()
        text = str(info.value)
        assert text.startswith("node 2: no SDO response within 0.05 s (")
        assert step in text
        # a drive that was already started is disabled again
        assert all(d.state in DISABLED for d in rig.drives)
    finally:
        rig.close()


def test_state_that_is_never_reached_times_out() -> None:
    rig = make_rig(faults=[PowerCut(0.0, 1000.0, PowerCutMode.VOLTAGE, joint=0)])
    rig.start_scenario()
    rig.medium.advance_to(rig.medium.now_ns() + 1)
    try:
        with pytest.raises(BringUpTimeout, match=r"node 1: no 'switched on' within 0\.05 s"):
            rig.group.bring_up()
        assert all(d.state in DISABLED for d in rig.drives)
    finally:
        rig.close()


def test_mode_that_is_never_displayed_times_out() -> None:
    rig = make_rig(interceptors={0: {"fake_upload": {(0x6061, 0): 0}}})
    try:
        with pytest.raises(BringUpTimeout, match=r"node 1: no mode display 10 within 0\.05 s"):
            rig.group.bring_up()
    finally:
        rig.close()


def test_drive_in_fault_at_bring_up_is_reset_and_times_out_when_the_fault_stays() -> None:
    rig = make_rig(faults=[Overtemperature(0.0, 1000.0, joint=1)])
    rig.start_scenario()
    rig.medium.advance_to(rig.medium.now_ns() + 1)
    try:
        with pytest.raises(BringUpTimeout, match=r"node 2: no fault cleared within 0\.05 s"):
            rig.group.bring_up()
        assert any(
            "shows a fault: fault reset" in t for t in rig.events.texts(Level.INFO, "cia402.node2")
        )
        assert all(d.state in DISABLED for d in rig.drives)
    finally:
        rig.close()


def test_bus_load_above_ceiling_is_refused_before_any_frame() -> None:
    rig = make_rig()
    try:
        with pytest.raises(BusLoadError, match=r"bus load 98\.0 % exceeds the ceiling 80\.0 %"):
            DriveGroup(rig.bus, joints(4), DriveSettings(), rig.events)
    finally:
        rig.close()


def test_cyclic_use_before_bring_up_is_refused(rig: SimRig) -> None:
    with pytest.raises(DriveStateError):
        rig.group.write_torques((0.0, 0.0), 0)
    with pytest.raises(DriveStateError):
        rig.group.constants()
    rig.group.bring_up()
    with pytest.raises(CommandError):
        rig.group.write_torques((0.0,), 0)
    with pytest.raises(DriveStateError):
        rig.group.bring_up()


# --- faults in the cycle -------------------------------------------------------------
def test_fault_reset_and_re_enable_on_the_simulated_drive() -> None:
    rig = make_rig(
        faults=[Overtemperature(0.02, 0.06, joint=0)],
        on_fault="reset",
        reset_retries=3,
        step_timeout_s=0.03,
    )
    try:
        rig.group.bring_up()
        rig.start_scenario()
        statuses = rig.run(200, (2.0, 2.0))
        assert statuses[0] is HealthStatus.OK
        assert HealthStatus.RECOVERING in statuses
        assert HealthStatus.STOP not in statuses
        assert statuses[-1] is HealthStatus.OK
        assert rig.drives[0].state is State.OPERATION_ENABLED
        assert rig.plant.tau[0] == pytest.approx(2.0, abs=0.033)
        errors = rig.events.texts(Level.ERROR, "cia402.node1")
        assert any("EMCY 0x4310 excess temperature drive" in t for t in errors)
        infos = rig.events.texts(Level.INFO, "cia402.node1")
        assert any("rising edge of bit 7" in t for t in infos)
        assert any("re-enabled" in t for t in infos)
        assert rig.group.counters["resets"] >= 2  # the first reset comes while still hot
    finally:
        rig.close()


def test_fault_with_safe_stop_policy_stops_and_zeroes_torque() -> None:
    rig = make_rig(faults=[Overtemperature(0.02, 10.0, joint=1)], on_fault="safe_stop")
    try:
        rig.group.bring_up()
        rig.start_scenario()
        statuses = rig.run(40, (2.0, 2.0))
        assert statuses[-1] is HealthStatus.STOP
        health = rig.group.health(rig.medium.now_ns())
        assert health.node == 2
        assert health.reason == "drive_fault"
        assert "EMCY 0x4310" in health.detail
        assert rig.plant.tau == [0.0, 0.0]  # the healthy drive is stopped too
        rig.group.safe_stop(rig.medium.now_ns())
        assert all(d.state in DISABLED for d in rig.drives)
    finally:
        rig.close()


def test_heartbeat_loss_stops_and_shutdown_survives_the_silent_node() -> None:
    rig = make_rig(faults=[Silent(0.1, 10.0, joint=1)])
    try:
        rig.group.bring_up()
        rig.start_scenario()
        statuses = rig.run(300, (1.0, 1.0))
        assert statuses[50] is HealthStatus.OK
        assert statuses[-1] is HealthStatus.STOP
        health = rig.group.health(rig.medium.now_ns())
        assert health.node == 2
        assert health.reason == "heartbeat_loss"
        assert "heartbeat lost" in health.detail
        first_stop = statuses.index(HealthStatus.STOP)
        assert 150 <= first_stop <= 260  # last beat before 0.1 s, timeout 0.15 s
        rig.group.safe_stop(rig.medium.now_ns())  # node 2 does not answer: logged, not raised
        rig.group.safe_stop(rig.medium.now_ns())  # idempotent
        assert rig.drives[0].state in DISABLED
        assert any(t.startswith("node 2: silent") for t in rig.events.texts(Level.ERROR))
    finally:
        rig.close()


def test_nmt_state_change_stops() -> None:
    # the drive's RPDO watchdog off, so that the heartbeat, not an RPDO timeout, tells first
    rig = make_rig(drive_options=NO_WATCHDOGS)
    rig.group.bring_up()
    rig.run(5)
    tester = Port(rig.medium, name="tester")
    tester.send(can.Message(arbitration_id=0, data=bytes((0x80, 1)), is_extended_id=False))
    statuses = rig.run(80)
    tester.close()
    assert statuses[-1] is HealthStatus.STOP
    health = rig.group.health(0)
    assert health.reason == "nmt_state"
    assert health.detail == "node 1: NMT state changed to pre-operational (heartbeat)"
    rig.close()


def test_bad_frames_are_ignored_and_counted(rig: SimRig) -> None:
    rig.group.bring_up()
    rig.run(3)
    before = list(rig.group.position_raw)
    tester = Port(rig.medium, name="tester")
    bad = [
        can.Message(arbitration_id=0x181, data=bytes(7), is_extended_id=False),
        can.Message(arbitration_id=0x182, data=bytes(4), is_extended_id=False),
        can.Message(arbitration_id=0x701, data=b"\x05\x05", is_extended_id=False),
        can.Message(arbitration_id=0x081, data=bytes(3), is_extended_id=False),
        can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False),
        can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=True),
        can.Message(arbitration_id=0x182, is_remote_frame=True, dlc=8, is_extended_id=False),
    ]
    group = rig.group
    group.begin_cycle()
    for frame in bad:
        tester.send(frame)
    rig.medium.advance_to(rig.medium.now_ns() + 2 * MS)
    while (msg := rig.bus.recv(0)) is not None:
        group.on_frame(msg, rig.medium.now_ns())
    tester.close()
    counters = group.counters
    assert counters["bad_length"] == 4
    assert counters["unknown_id"] == 3
    assert counters["emcy"] == 0
    assert group.position_raw == before
    assert not group.feedback_complete
    assert rig.run(3) == [HealthStatus.OK] * 3


def test_error_frames_are_counted(rig: SimRig) -> None:
    rig.group.bring_up()
    rig.group.on_frame(can.Message(is_error_frame=True), 0)
    assert rig.group.counters["error_frames"] == 1


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    frames=st.lists(
        st.tuples(
            st.sampled_from([0x081, 0x082, 0x181, 0x182, 0x281, 0x701, 0x702, 0x123, 0x581]),
            st.binary(max_size=8),
            st.booleans(),
        ),
        max_size=20,
    )
)
def test_fuzzed_frames_through_the_group_never_raise(
    brought_up: SimRig, frames: list[tuple[int, bytes, bool]]
) -> None:
    group = brought_up.group
    for can_id, data, extended in frames:
        group.on_frame(can.Message(arbitration_id=can_id, data=data, is_extended_id=extended), 0)
        group.write_torques((1.0, -1.0), 0)
        group.health(0)
        assert all(math.isfinite(q) for q in group.q)
        assert all(math.isfinite(t) for t in group.torque_actual)


@pytest.fixture(scope="module")
def brought_up() -> Iterator[SimRig]:
    r = SimRig()
    r.group.bring_up()
    yield r
    r.close()


# --- shutdown and SYNC ---------------------------------------------------------------
def test_shutdown_leaves_every_drive_disabled() -> None:
    rig = make_rig()
    rig.group.bring_up()
    rig.run(20, (3.0, 3.0))
    rig.group.shutdown()
    for drive in rig.drives:
        assert drive.state in DISABLED
        assert drive.nmt_state == NmtState.PRE_OPERATIONAL
    assert rig.plant.tau == [0.0, 0.0]
    rig.group.shutdown()  # idempotent
    assert can.Notifier.find_instances(rig.bus) == ()
    rig.close()


def test_shutdown_on_a_dead_bus_logs_and_does_not_raise(rig: SimRig) -> None:
    rig.group.bring_up()
    rig.run(3)
    rig.bus.shutdown()
    rig.group.shutdown()
    assert rig.events.texts(Level.ERROR)


def test_kernel_sync_drives_the_cycle_and_stops_at_shutdown() -> None:
    rig = make_rig()
    rig.group.bring_up()
    task = rig.group.start_kernel_sync(0.001)
    with pytest.raises(DriveStateError):
        rig.group.start_kernel_sync(0.001)
    start = rig.medium.now_ns()
    for k in range(1, 11):
        rig.group.begin_cycle()
        rig.medium.advance_to(start + k * MS)
        while (msg := rig.bus.recv(0)) is not None:
            rig.group.on_frame(msg, round(msg.timestamp * 1e9))
        rig.group.write_torques((0.0, 0.0), rig.medium.now_ns())
    assert rig.group.counters["tpdo1"] >= 18
    rig.group.shutdown()
    assert all(d.state in DISABLED for d in rig.drives)
    count = rig.group.counters["tpdo1"]
    rig.medium.advance_to(rig.medium.now_ns() + 10 * MS)
    frames = []
    while (msg := rig.bus.recv(0)) is not None:
        frames.append(msg)
    assert not [f for f in frames if f.arbitration_id in (0x181, 0x182)]
    assert task is not None and count >= 18
    rig.close()
