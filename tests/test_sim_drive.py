"""The simulated CiA 402 drive, in lockstep on a medium, against a 1-DOF fake plant."""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Iterator, Sequence

import can
import canopen
import pytest
from canopen.sdo import SdoAbortedError

from cia402.emcy import EmcyCode
from cia402.objects import Mode, NmtState, State, StatusBit
from virtual_bus.bus import VirtualBus
from virtual_bus.cia402_sim import Cia402StateMachine
from virtual_bus.drive import SimDrive
from virtual_bus.drive_faults import (
    DriveFault,
    EncoderGlitch,
    Overtemperature,
    PowerCut,
    PowerCutMode,
    Silent,
)
from virtual_bus.medium import Medium
from virtual_bus.plant import PlantError
from virtual_bus.port import Port
from virtual_bus.spec import DEFAULT_EDS, DriveSpec

MS = 1_000_000
NODE = 1
SYNC = 0x80
RPDO1 = 0x200 + NODE
TPDO1 = 0x180 + NODE
EMCY = 0x80 + NODE
HEARTBEAT = 0x700 + NODE
SDO_RX = 0x600 + NODE
SDO_TX = 0x580 + NODE


class FakePlant:
    """Joints of unit inertia, explicit Euler at the call times; the torque acts at once."""

    def __init__(self, n: int = 2, q0: Sequence[float] = (0.0, 0.0)) -> None:
        self.q = list(q0)[:n]
        self.qd = [0.0] * n
        self.tau = [0.0] * n
        self.t_ns = 0
        self.history: list[tuple[int, int, float]] = []

    def advance_to(self, t_ns: int) -> None:
        dt = (t_ns - self.t_ns) / 1e9
        if dt <= 0:
            return
        for i in range(len(self.q)):
            self.q[i] += self.qd[i] * dt
            self.qd[i] += self.tau[i] * dt
        self.t_ns = t_ns

    def joint_position(self, i: int) -> float:
        return self.q[i]

    def joint_velocity(self, i: int) -> float:
        return self.qd[i]

    def set_joint_torque(self, i: int, tau: float) -> None:
        if tau != self.tau[i]:
            self.history.append((self.t_ns, i, tau))
        self.tau[i] = tau

    def applied_torque(self, i: int) -> float:
        return self.tau[i]


class Bench:
    """One drive on a lockstep medium, a raw tester port and a sniffer."""

    def __init__(
        self, spec: DriveSpec, faults: Sequence[DriveFault] = (), plant: FakePlant | None = None
    ) -> None:
        self.medium = Medium(name="bench")
        self.plant = plant or FakePlant()
        self.drive = SimDrive(spec, self.plant, faults)
        self.port = Port(self.medium, self.drive.on_frame, name="drive")
        self.tester = Port(self.medium, name="tester")
        self.drive.start(self.port)
        self.drive.start_scenario(0)

    def send(self, can_id: int, data: bytes = b"") -> None:
        self.tester.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def run(self, ms: float = 1.0) -> list[can.Message]:
        self.medium.advance_to(self.medium.now_ns() + round(ms * MS))
        frames = list(self.tester.queue)
        self.tester.queue.clear()
        return frames

    def sync(self) -> list[can.Message]:
        self.send(SYNC)
        return self.run(1.0)

    def rpdo(self, controlword: int, permille: int) -> None:
        """Send RPDO1 and let it arrive (a SYNC sent at the same time would win arbitration)."""
        self.send(RPDO1, struct.pack("<Hh", controlword, permille))
        self.medium.advance_to(self.medium.now_ns() + MS // 5)

    def sdo_write(self, index: int, sub: int, value: int, size: int) -> can.Message:
        command = 0x23 | ((4 - size) << 2)
        payload = struct.pack("<BHB", command, index, sub) + value.to_bytes(
            4, "little", signed=value < 0
        )
        self.send(SDO_RX, payload)
        return next(f for f in self.run(1.0) if f.arbitration_id == SDO_TX)

    def sdo_read(self, index: int, sub: int = 0) -> bytes:
        self.send(SDO_RX, struct.pack("<BHB4x", 0x40, index, sub))
        reply = next(f for f in self.run(1.0) if f.arbitration_id == SDO_TX)
        assert reply.data[0] & 0xE0 == 0x40, f"SDO abort {reply.data.hex()}"
        size = 4 - ((reply.data[0] >> 2) & 3)
        return bytes(reply.data[4 : 4 + size])

    def enable(self) -> None:
        """NMT start, mode 10, then 0x06 → 0x07 → 0x0F by RPDO, each applied at a SYNC."""
        self.send(0x000, bytes((1, NODE)))
        self.run()
        assert self.sdo_write(0x6060, 0, Mode.CYCLIC_SYNC_TORQUE, 1).data[0] == 0x60
        for controlword in (0x06, 0x07, 0x0F):
            self.rpdo(controlword, 0)
            self.sync()
        assert self.drive.state is State.OPERATION_ENABLED


def tpdo1(frames: list[can.Message]) -> tuple[int, int, int]:
    frame = next(f for f in frames if f.arbitration_id == TPDO1)
    statusword, position, torque = struct.unpack("<Hih", frame.data)
    return statusword, position, torque


def emcy_codes(frames: list[can.Message]) -> list[int]:
    return [struct.unpack_from("<H", f.data)[0] for f in frames if f.arbitration_id == EMCY]


@pytest.fixture
def spec() -> DriveSpec:
    return DriveSpec(
        node_id=NODE,
        joint=0,
        counts_per_rev=4096,
        gear_ratio=50.0,
        rated_torque=0.5,
        max_torque=1000,
    )


@pytest.fixture
def bench(spec: DriveSpec) -> Bench:
    return Bench(spec)


# -- CiA 402 automaton --------------------------------------------------------------------------

TRANSITIONS = [
    (State.SWITCH_ON_DISABLED, 0x06, State.READY_TO_SWITCH_ON),
    (State.SWITCH_ON_DISABLED, 0x07, State.SWITCH_ON_DISABLED),
    (State.SWITCH_ON_DISABLED, 0x0F, State.SWITCH_ON_DISABLED),
    (State.READY_TO_SWITCH_ON, 0x07, State.SWITCHED_ON),
    (State.READY_TO_SWITCH_ON, 0x0F, State.OPERATION_ENABLED),
    (State.READY_TO_SWITCH_ON, 0x00, State.SWITCH_ON_DISABLED),
    (State.READY_TO_SWITCH_ON, 0x02, State.SWITCH_ON_DISABLED),
    (State.SWITCHED_ON, 0x0F, State.OPERATION_ENABLED),
    (State.SWITCHED_ON, 0x06, State.READY_TO_SWITCH_ON),
    (State.SWITCHED_ON, 0x00, State.SWITCH_ON_DISABLED),
    (State.OPERATION_ENABLED, 0x07, State.SWITCHED_ON),
    (State.OPERATION_ENABLED, 0x06, State.READY_TO_SWITCH_ON),
    (State.OPERATION_ENABLED, 0x00, State.SWITCH_ON_DISABLED),
    (State.OPERATION_ENABLED, 0x02, State.QUICK_STOP_ACTIVE),
    (State.OPERATION_ENABLED, 0x0F, State.OPERATION_ENABLED),
    (State.QUICK_STOP_ACTIVE, 0x00, State.SWITCH_ON_DISABLED),
    (State.FAULT, 0x06, State.FAULT),
    (State.FAULT, 0x0F, State.FAULT),
]


@pytest.mark.parametrize(("before", "controlword", "after"), TRANSITIONS)
def test_state_machine_transitions(before: State, controlword: int, after: State) -> None:
    machine = Cia402StateMachine(quick_stop_option=6)
    machine.state = before
    machine.apply(controlword, voltage=True, cst_mode=True, fault_present=False)
    assert machine.state is after


def test_switch_on_needs_voltage_and_enable_needs_cst() -> None:
    machine = Cia402StateMachine()
    machine.state = State.READY_TO_SWITCH_ON
    machine.apply(0x07, voltage=False, cst_mode=True, fault_present=False)
    assert machine.state is State.READY_TO_SWITCH_ON
    machine.apply(0x07, voltage=True, cst_mode=False, fault_present=False)
    machine.apply(0x0F, voltage=True, cst_mode=False, fault_present=False)
    assert machine.state is State.SWITCHED_ON


def test_quick_stop_option_2_ends_switch_on_disabled() -> None:
    machine = Cia402StateMachine(quick_stop_option=2)
    machine.state = State.OPERATION_ENABLED
    machine.apply(0x02, voltage=True, cst_mode=True, fault_present=False)
    machine.after_quick_stop()
    assert machine.state is State.SWITCH_ON_DISABLED


def test_fault_reset_only_on_rising_edge() -> None:
    machine = Cia402StateMachine()
    machine.apply(0x80, voltage=True, cst_mode=True, fault_present=False)  # bit 7 already high
    machine.fault()
    assert not machine.apply(0x80, voltage=True, cst_mode=True, fault_present=False)
    assert machine.state is State.FAULT
    machine.apply(0x00, voltage=True, cst_mode=True, fault_present=False)
    assert machine.apply(0x80, voltage=True, cst_mode=True, fault_present=False)
    assert machine.state is State.SWITCH_ON_DISABLED


def test_fault_reset_refused_while_the_cause_is_present() -> None:
    machine = Cia402StateMachine()
    machine.fault()
    assert not machine.apply(0x80, voltage=True, cst_mode=True, fault_present=True)
    assert machine.state is State.FAULT


# -- NMT, heartbeat, boot-up ---------------------------------------------------------------------


def test_boot_up_on_start_and_after_resets(spec: DriveSpec) -> None:
    medium = Medium()
    sniffer = Port(medium, name="sniffer")
    drive = SimDrive(spec, FakePlant())
    drive.start(Port(medium, drive.on_frame))
    tester = Port(medium, name="tester")
    medium.advance_to(MS)
    assert [(f.arbitration_id, bytes(f.data)) for f in sniffer.queue] == [(HEARTBEAT, b"\x00")]
    assert drive.nmt_state == NmtState.PRE_OPERATIONAL
    for command in (129, 130):
        sniffer.queue.clear()
        tester.send(can.Message(arbitration_id=0, data=bytes((command, 0)), is_extended_id=False))
        medium.advance_to(medium.now_ns() + MS)
        boots = [f for f in sniffer.queue if f.arbitration_id == HEARTBEAT]
        assert [bytes(f.data) for f in boots] == [b"\x00"]
        assert drive.nmt_state == NmtState.PRE_OPERATIONAL


def test_heartbeat_period_from_0x1017(bench: Bench) -> None:
    assert bench.sdo_write(0x1017, 0, 10, 2).data[0] == 0x60
    beats = [f for f in bench.run(100.0) if f.arbitration_id == HEARTBEAT]
    assert len(beats) == 10
    assert all(bytes(f.data) == bytes((NmtState.PRE_OPERATIONAL,)) for f in beats)
    assert bench.sdo_write(0x1017, 0, 0, 2).data[0] == 0x60
    assert not [f for f in bench.run(50.0) if f.arbitration_id == HEARTBEAT]


def test_pdos_only_in_operational_and_no_sdo_when_stopped(bench: Bench) -> None:
    assert not [f for f in bench.sync() if f.arbitration_id == TPDO1]
    bench.send(0, bytes((1, NODE)))
    bench.run()
    assert [f for f in bench.sync() if f.arbitration_id == TPDO1]
    bench.send(0, bytes((2, NODE)))
    bench.run()
    bench.send(SDO_RX, struct.pack("<BHB4x", 0x40, 0x1000, 0))
    frames = bench.sync()
    assert not [f for f in frames if f.arbitration_id in (SDO_TX, TPDO1)]


# -- SDO through canopen as master ---------------------------------------------------------------


@pytest.fixture
def master(bench: Bench) -> Iterator[canopen.RemoteNode]:
    bus = VirtualBus(channel="bench-master", medium=bench.medium)
    network = canopen.Network(bus)
    network.NOTIFIER_CYCLE = 0.05  # recv timeout of its thread: a quick disconnect
    network.connect()
    node = network.add_node(NODE, str(DEFAULT_EDS))
    node.sdo.RESPONSE_TIMEOUT = 2.0
    try:
        yield node
    finally:
        network.disconnect()


def test_sdo_upload_device_type_and_mode_mirror(master: canopen.RemoteNode) -> None:
    assert master.sdo[0x1000].raw == 0x00020192
    assert master.sdo[0x6502].raw & (1 << 9)
    assert master.sdo[0x6061].raw == 0
    master.sdo[0x6060].raw = 10
    assert master.sdo[0x6061].raw == 10


def test_unsupported_mode_and_out_of_range_are_aborted(master: canopen.RemoteNode) -> None:
    with pytest.raises(SdoAbortedError) as mode:
        master.sdo[0x6060].raw = 8
    assert mode.value.code == 0x06090030
    with pytest.raises(SdoAbortedError) as high:
        master.sdo[0x6072].raw = 3001
    assert high.value.code == 0x06090031
    with pytest.raises(SdoAbortedError) as readonly:
        master.sdo[0x6041].raw = 0
    assert readonly.value.code == 0x06010002


def test_identity_encoder_and_gear_objects(master: canopen.RemoteNode, spec: DriveSpec) -> None:
    assert master.sdo[0x608F][1].raw == spec.counts_per_rev
    assert master.sdo[0x6091][1].raw == 50
    assert master.sdo[0x6091][2].raw == 1
    assert master.sdo[0x6076].raw == 500
    assert master.sdo[0x1018][4].raw == 0x50534D00 + NODE


def test_tpdo_remap_by_the_standard_sequence(bench: Bench, master: canopen.RemoteNode) -> None:
    master.tpdo.read()
    tpdo = master.tpdo[1]
    tpdo.clear()
    tpdo.add_variable(0x6041)
    tpdo.add_variable(0x606C)
    tpdo.trans_type = 1
    tpdo.enabled = True
    tpdo.save()
    master.nmt.send_command(1)
    bench.plant.qd[0] = 1.0
    frame = next(f for f in bench.sync() if f.arbitration_id == TPDO1)
    statusword, velocity = struct.unpack("<Hi", frame.data)
    assert statusword & 0x6F == 0x40 | 0x00  # switch on disabled
    assert velocity == round(4096 * 50.0 / (2 * math.pi))


def test_mapping_change_refused_while_pdo_valid(master: canopen.RemoteNode) -> None:
    with pytest.raises(SdoAbortedError) as exc:
        master.sdo[0x1A00][0].raw = 0
    assert exc.value.code == 0x08000022
    master.sdo[0x1800][1].raw = 0x80000181
    master.sdo[0x1A00][0].raw = 0
    with pytest.raises(SdoAbortedError) as not_mappable:
        master.sdo[0x1A00][1].raw = 0x60760020  # rated torque: not PDO mappable
    assert not_mappable.value.code == 0x06040041


# -- cyclic --------------------------------------------------------------------------------------


def test_tpdo_content(bench: Bench, spec: DriveSpec) -> None:
    bench.plant.q[0] = 0.3
    bench.enable()
    statusword, position, torque = tpdo1(bench.sync())
    assert statusword & 0x6F == 0x27
    assert statusword & (StatusBit.VOLTAGE_ENABLED | StatusBit.REMOTE | StatusBit.FOLLOWS_COMMAND)
    assert position == round(0.3 * spec.gear_ratio * spec.counts_per_rev / (2 * math.pi))
    assert torque == 0


def test_rpdo_applied_at_next_sync_and_clamped(bench: Bench, spec: DriveSpec) -> None:
    bench.enable()
    bench.rpdo(0x0F, 200)
    bench.run()
    assert bench.plant.tau[0] == 0.0  # not before the SYNC
    bench.sync()
    full = spec.rated_torque * spec.gear_ratio
    assert bench.plant.tau[0] == pytest.approx(0.2 * full)
    bench.rpdo(0x0F, 2500)  # above 0x6072 = 1000 ‰
    bench.sync()
    assert bench.plant.tau[0] == pytest.approx(1.0 * full)
    statusword, _, torque = tpdo1(bench.sync())
    assert statusword & StatusBit.INTERNAL_LIMIT_ACTIVE
    assert torque == 1000


def test_sign_and_efficiency_scale_torque() -> None:
    spec = DriveSpec(
        node_id=NODE,
        joint=0,
        gear_ratio=100.0,
        sign=-1,
        rated_torque=0.5,
        efficiency=0.8,
        max_torque=3000,
    )
    bench = Bench(spec)
    bench.enable()
    bench.rpdo(0x0F, 100)
    bench.sync()
    assert bench.plant.tau[0] == pytest.approx(-0.1 * 0.5 * 100.0 * 0.8)
    _, _, torque = tpdo1(bench.sync())
    assert torque == 100


def test_sync_timeout_faults_with_emcy(bench: Bench) -> None:
    bench.enable()
    bench.rpdo(0x0F, 300)
    bench.sync()
    assert bench.plant.tau[0] != 0.0
    frames: list[can.Message] = []
    for _ in range(25):  # commands keep coming, SYNC does not
        bench.rpdo(0x0F, 300)
        frames += bench.run(0.8)
    assert emcy_codes(frames) == [EmcyCode.HEARTBEAT_ERROR]
    assert bench.drive.state is State.FAULT
    assert bench.plant.tau[0] == 0.0


def test_command_timeout_faults_with_emcy(bench: Bench) -> None:
    bench.enable()
    frames: list[can.Message] = []
    for _ in range(30):
        frames += bench.sync()
    assert emcy_codes(frames) == [EmcyCode.RPDO_TIMEOUT]
    assert bench.drive.state is State.FAULT
    assert bench.drive.error_code == EmcyCode.RPDO_TIMEOUT


def test_fault_reset_over_rpdo_sends_error_reset_emcy(bench: Bench) -> None:
    bench.enable()
    bench.run(30.0)
    assert bench.drive.state is State.FAULT
    bench.rpdo(0x80, 0)
    frames = bench.sync()
    assert emcy_codes(frames) == [0x0000]
    assert bench.drive.state is State.SWITCH_ON_DISABLED
    bench.rpdo(0x80, 0)  # bit 7 still high: no second reset
    assert emcy_codes(bench.sync()) == []


def test_no_emcy_in_nmt_stopped(spec: DriveSpec) -> None:
    bench = Bench(spec, [Overtemperature(0.020, 0.050)])
    bench.run()
    bench.send(0, bytes((2, NODE)))  # NMT stop, drive not enabled: no fault of its own
    frames = bench.run(30.0)
    assert bench.drive.error_code == EmcyCode.EXCESS_TEMPERATURE_DRIVE  # the fault is there ...
    assert emcy_codes(frames) == []  # ... but a stopped node sends no EMCY (CiA 301)


def test_nmt_stop_while_enabled_faults(bench: Bench) -> None:
    bench.enable()
    bench.send(0, bytes((2, NODE)))
    frames = bench.run()
    assert emcy_codes(frames) == [EmcyCode.COMMUNICATION]
    assert bench.drive.state is State.FAULT


# -- injected faults -----------------------------------------------------------------------------


def test_power_cut_voltage_mode_keeps_state_and_resumes(spec: DriveSpec) -> None:
    bench = Bench(spec, [PowerCut(0.030, 0.040, PowerCutMode.VOLTAGE)])
    bench.enable()
    frames: list[can.Message] = []
    while bench.medium.now_ns() < 45 * MS:
        bench.rpdo(0x0F, 100)
        frames += bench.sync()
    during = [tpdo1([f]) for f in frames if f.arbitration_id == TPDO1]
    assert any(not sw & StatusBit.VOLTAGE_ENABLED and sw & StatusBit.WARNING for sw, _, _ in during)
    assert all(sw & 0x6F == 0x27 for sw, _, _ in during)
    zero_while_cut = [tau for t, _, tau in bench.plant.history if 30 * MS <= t < 40 * MS]
    assert zero_while_cut == [0.0]
    assert bench.plant.tau[0] != 0.0
    assert emcy_codes(frames) == []


def test_power_cut_undervoltage_faults_until_power_returns(spec: DriveSpec) -> None:
    bench = Bench(spec, [PowerCut(0.030, 0.040, PowerCutMode.UNDERVOLTAGE)])
    bench.enable()
    frames: list[can.Message] = []
    while bench.medium.now_ns() < 32 * MS:
        bench.rpdo(0x0F, 100)
        frames += bench.sync()
    assert emcy_codes(frames) == [EmcyCode.DC_LINK_UNDER_VOLTAGE]
    bench.rpdo(0x80, 0)
    bench.sync()
    assert bench.drive.state is State.FAULT  # the supply is still down
    bench.run(10.0)
    bench.rpdo(0x00, 0)
    bench.sync()
    bench.rpdo(0x80, 0)
    bench.sync()
    assert bench.drive.state is State.SWITCH_ON_DISABLED


def test_encoder_glitch_is_one_sample(spec: DriveSpec) -> None:
    bench = Bench(spec, [EncoderGlitch(0.0105, 5000)])
    bench.send(0, bytes((1, NODE)))
    bench.run()
    positions = [tpdo1(bench.sync())[1] for _ in range(15)]
    assert [p for p in positions if p] == [5000]


def test_silent_node_sends_nothing(spec: DriveSpec) -> None:
    bench = Bench(spec, [Silent(0.005, 0.015)])
    bench.send(0, bytes((1, NODE)))
    bench.run()
    counts = []
    for _ in range(20):
        counts.append(len([f for f in bench.sync() if f.arbitration_id == TPDO1]))
    assert counts[:4] == [1] * 4
    assert counts[5:14] == [0] * 9
    assert counts[15:] == [1] * 5


def test_overtemperature_faults_and_blocks_reset(spec: DriveSpec) -> None:
    bench = Bench(spec, [Overtemperature(0.020, 0.050)])
    bench.enable()
    frames: list[can.Message] = []
    while bench.medium.now_ns() < 25 * MS:
        bench.rpdo(0x0F, 0)
        frames += bench.sync()
    assert emcy_codes(frames) == [EmcyCode.EXCESS_TEMPERATURE_DRIVE]
    assert bench.drive.error_code == EmcyCode.EXCESS_TEMPERATURE_DRIVE
    bench.rpdo(0x00, 0)
    bench.sync()
    bench.rpdo(0x80, 0)
    bench.sync()
    assert bench.drive.state is State.FAULT
    bench.run(30.0)
    bench.rpdo(0x00, 0)
    bench.sync()
    bench.rpdo(0x80, 0)
    assert emcy_codes(bench.sync()) == [0x0000]
    assert bench.drive.state is State.SWITCH_ON_DISABLED


def test_two_buses_see_the_same_frames_deterministically(spec: DriveSpec) -> None:
    def trace() -> list[tuple[int, bytes, float]]:
        bench = Bench(spec, [EncoderGlitch(0.004, 7)])
        bench.enable()
        out = []
        for k in range(20):
            bench.rpdo(0x0F, 10 * k)
            out += [(f.arbitration_id, bytes(f.data), f.timestamp) for f in bench.sync()]
        return out

    assert trace() == trace()


class BreakingPlant(FakePlant):
    """Leaves its working mode at 20 ms, as the five-bar does near a singularity."""

    def advance_to(self, t_ns: int) -> None:
        if t_ns >= 20 * MS:
            raise PlantError("left its working mode")
        super().advance_to(t_ns)


def test_a_failing_plant_blocks_the_motor(spec: DriveSpec) -> None:
    bench = Bench(spec, plant=BreakingPlant())
    bench.enable()
    frames: list[can.Message] = []
    while bench.medium.now_ns() < 30 * MS:
        bench.rpdo(0x0F, 100)
        frames += bench.sync()
    assert emcy_codes(frames) == [EmcyCode.MOTOR_BLOCKED]
    assert bench.medium.callback_errors == 0
    bench.rpdo(0x00, 0)
    bench.sync()
    bench.rpdo(0x80, 0)
    bench.sync()
    assert bench.drive.state is State.FAULT
    bench.send(0, bytes((129, NODE)))  # a reset node does not repair the mechanism
    assert emcy_codes(bench.run() + bench.sync()) == [EmcyCode.MOTOR_BLOCKED]
    assert bench.drive.state is State.FAULT


def test_stored_heartbeat_period_survives_reset_communication(spec: DriveSpec) -> None:
    bench = Bench(dataclasses.replace(spec, heartbeat_period=0.005))
    assert bench.sdo_write(0x1017, 0, 50, 2).data[0] == 0x60
    bench.send(0, bytes((130, NODE)))
    beats = [f for f in bench.run(20.5) if f.arbitration_id == HEARTBEAT]
    assert [bytes(f.data) for f in beats] == [b"\x00"] + [b"\x7f"] * 4


def test_position_wraps_around_int32(bench: Bench, spec: DriveSpec) -> None:
    k = spec.gear_ratio * spec.counts_per_rev / (2 * math.pi)
    bench.plant.q[0] = (2**31 + 1000) / k  # just past the int32 range
    bench.send(0, bytes((1, NODE)))
    bench.run()
    _, position, _ = tpdo1(bench.sync())
    assert position == round(bench.plant.q[0] * k) - 2**32


def test_tpdo_transmission_type_divides_the_sync(bench: Bench, master: canopen.RemoteNode) -> None:
    master.tpdo.read()
    master.tpdo[1].trans_type = 3
    master.tpdo[1].save()
    master.nmt.send_command(1)
    counts = [len([f for f in bench.sync() if f.arbitration_id == TPDO1]) for _ in range(9)]
    assert counts == [0, 0, 1] * 3
    with pytest.raises(SdoAbortedError):
        master.sdo[0x1800][2].raw = 255  # event-driven TPDOs: not supported by this drive


@pytest.mark.parametrize(
    ("option", "ends_in"), [(4, "SWITCH_ON_DISABLED"), (8, "QUICK_STOP_ACTIVE")]
)
def test_quick_stop_options_4_and_8_are_valid(option: int, ends_in: str) -> None:
    # CiA 402 0x605A: 1-4 end in 'switch on disabled', 5-8 stay in 'quick stop active'.
    machine = Cia402StateMachine(quick_stop_option=option)
    machine.state = State.QUICK_STOP_ACTIVE
    machine.after_quick_stop()
    assert machine.state is State[ends_in]
