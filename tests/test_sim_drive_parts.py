"""The parts of the simulated drive, each on its own: NMT slave, EMCY producer, PDO exchange,
plant coupling, CiA 402 application (issue 15: SimDrive split along its jobs)."""

from __future__ import annotations

import math
import struct
import types

import pytest
from canopen.sdo import SdoAbortedError

from cia402 import objects
from cia402.emcy import EMCY_FRAME, EmcyCode, ErrorRegister
from cia402.objects import NmtCommand, NmtState, State, StatusBit
from virtual_bus.drive_application import DriveApplication
from virtual_bus.drive_dictionary import DriveDictionary
from virtual_bus.drive_emcy import EmcyProducer
from virtual_bus.drive_faults import FaultState, FaultTimeline, PowerCut, PowerCutMode
from virtual_bus.drive_nmt import NmtSlave
from virtual_bus.drive_pdo_exchange import PdoExchange
from virtual_bus.drive_plant_coupling import PlantCoupling
from virtual_bus.errors import PlantError, VirtualBusOperationError
from virtual_bus.spec import DEFAULT_EDS, DriveSpec

NODE = 3


class Sent:
    """A transmit callable that keeps what it was given."""

    def __init__(self) -> None:
        self.frames: list[tuple[int, bytes]] = []

    def __call__(self, can_id: int, data: bytes) -> None:
        self.frames.append((can_id, bytes(data)))


class Hooks:
    """NMT hooks that record their calls."""

    def __init__(self) -> None:
        self.calls: list[str] = []

    def connection_lost(self) -> None:
        self.calls.append("connection_lost")

    def reset_node(self) -> None:
        self.calls.append("reset_node")

    def reset_communication(self) -> None:
        self.calls.append("reset_communication")

    def nmt_changed(self) -> None:
        self.calls.append("nmt_changed")


def test_nmt_slave_takes_its_commands_and_the_broadcast_only() -> None:
    sent, hooks = Sent(), Hooks()
    nmt = NmtSlave(NODE, sent, hooks)
    nmt.boot(None, 0)
    assert sent.frames == [(objects.COB_HEARTBEAT + NODE, b"\x00")]
    assert nmt.state == NmtState.PRE_OPERATIONAL
    nmt.on_command(bytearray((NmtCommand.START, NODE + 1)))  # another node's
    nmt.on_command(bytearray((NmtCommand.START,)))  # malformed
    assert nmt.state == NmtState.PRE_OPERATIONAL
    nmt.on_command(bytearray((NmtCommand.START, 0)))
    assert nmt.state == NmtState.OPERATIONAL
    hooks.calls.clear()
    nmt.on_command(bytearray((NmtCommand.STOP, NODE)))
    assert nmt.state == NmtState.STOPPED
    assert hooks.calls == ["connection_lost", "nmt_changed"]
    hooks.calls.clear()
    nmt.on_command(bytearray((NmtCommand.RESET_COMMUNICATION, NODE)))
    nmt.on_command(bytearray((NmtCommand.RESET_NODE, 0)))
    assert hooks.calls == [
        "connection_lost",
        "reset_communication",
        "connection_lost",
        "reset_node",
    ]


def test_emcy_producer_history_and_when_it_stays_silent() -> None:
    sent = Sent()
    dictionary = DriveDictionary(NODE, DEFAULT_EDS, sent)
    state = [int(NmtState.OPERATIONAL)]
    emcy = EmcyProducer(sent, dictionary.raw, lambda: state[0])
    for code in (0x1000, 0x2310, 0x3220, 0x4310, 0x8130):
        emcy.record(code)
    assert [emcy.read_history(sub) for sub in range(6)] == [4, 0x8130, 0x4310, 0x3220, 0x2310, 0]
    emcy.send(EmcyCode.RPDO_TIMEOUT, ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION)
    assert sent.frames == [
        (objects.COB_EMCY + NODE, EMCY_FRAME.pack(0x8250, 0x11, bytes(5))),
    ]
    state[0] = int(NmtState.STOPPED)
    emcy.send(EmcyCode.RPDO_TIMEOUT, 0x11)
    assert len(sent.frames) == 1  # never in NMT stopped (CiA 301)
    with pytest.raises(SdoAbortedError):
        emcy.write_history(0, 1)
    emcy.write_history(0, 0)
    assert emcy.read_history(0) == 0


def test_pdo_exchange_keeps_a_synchronous_rpdo_for_the_next_sync() -> None:
    sent = Sent()
    dictionary = DriveDictionary(NODE, DEFAULT_EDS, sent)
    live = types.SimpleNamespace(statusword=0x0237, position=-12, torque_actual=5)
    taken: list[tuple[str, int]] = []
    pdo = PdoExchange(dictionary, live, sent)
    pdo.bind(
        {},
        {
            objects.CONTROLWORD.index: lambda v: taken.append(("cw", v)),
            objects.TARGET_TORQUE.index: lambda v: taken.append(("torque", v)),
        },
        {},
    )
    rpdo = pdo.rpdo(objects.COB_RPDO1 + NODE)
    assert rpdo is not None and rpdo.synchronous  # the EDS: transmission type 1
    assert pdo.rpdo(0x999) is None
    assert pdo.receive(rpdo, bytearray(struct.pack("<Hh", 0x0F, -5))) is False
    assert taken == []
    pdo.send_tpdos()  # TPDO1 from the live attributes, in the EDS mapping's order
    assert sent.frames == [(objects.COB_TPDO1 + NODE, struct.pack("<Hih", 0x0237, -12, 5))]
    assert pdo.apply_pending() is True
    assert taken == [("cw", 0x0F), ("torque", -5)]
    assert pdo.apply_pending() is False
    pdo.receive(rpdo, bytearray(struct.pack("<Hh", 0x06, 1)))
    pdo.drop_pending()
    assert pdo.apply_pending() is False
    dictionary.store(objects.RPDO_COMM_BASE, objects.PDO_COMM_TRANSMISSION_TYPE)(255)
    pdo.invalidate()
    event = pdo.rpdo(objects.COB_RPDO1 + NODE)
    assert event is not None and not event.synchronous
    assert pdo.receive(event, bytearray(struct.pack("<Hh", 0x07, 9))) is True
    assert taken[-2:] == [("cw", 0x07), ("torque", 9)]  # at once


class OneJoint:
    """A joint at a fixed pose; advancing fails once ``broken`` is set."""

    def __init__(self) -> None:
        self.q, self.qd, self.tau = 0.25, -1.5, 0.0
        self.broken = False
        self.t_ns = 0

    def advance_to(self, t_ns: int) -> None:
        if self.broken:
            raise PlantError("jammed")
        self.t_ns = t_ns

    def joint_position(self, i: int) -> float:
        return self.q

    def joint_velocity(self, i: int) -> float:
        return self.qd

    def set_joint_torque(self, i: int, tau: float) -> None:
        self.tau = tau

    def applied_torque(self, i: int) -> float:
        return self.tau


def test_plant_coupling_converts_between_can_units_and_the_joint() -> None:
    spec = DriveSpec(node_id=NODE, joint=0, counts_per_rev=4096, gear_ratio=50.0, sign=-1)
    plant = OneJoint()
    failures: list[VirtualBusOperationError] = []
    coupling = PlantCoupling(spec, plant, failures.append)
    coupling.set_rated_torque(640)  # mN·m at the motor
    k = 50.0 * 4096 / (2 * math.pi)
    coupling.command(250, 1_000)  # 25 % of rated, output axis, joint frame (sign −1)
    assert plant.t_ns == 1_000
    assert plant.tau == pytest.approx(-0.25 * 0.640 * 50.0)
    position, velocity, torque = coupling.sample(2_000, glitch=7)
    assert position == round(-0.25 * k) + 7
    assert velocity == round(1.5 * k)
    assert torque == 250
    plant.broken = True
    coupling.sample(3_000, 0)
    assert [str(e) for e in failures] == ["jammed"]


def test_application_faults_and_resets_as_cia402_says() -> None:
    sent = Sent()
    dictionary = DriveDictionary(NODE, DEFAULT_EDS, sent)
    emcy = EmcyProducer(sent, dictionary.raw, lambda: int(NmtState.OPERATIONAL))
    faults = FaultState()
    changes: list[State] = []
    app = DriveApplication(faults, emcy, lambda: changes.append(app.state))
    app.power_on(quick_stop_option=2, abort_option=1, mode=10)
    app.max_torque = 100
    for controlword in (0x06, 0x0F):
        app.apply_controlword(controlword)
    assert changes == [State.READY_TO_SWITCH_ON, State.OPERATION_ENABLED]
    app.set_target(150)
    assert app.demand() == 100  # clamped at 0x6072
    assert app.statusword & StatusBit.INTERNAL_LIMIT_ACTIVE
    faults.update(FaultTimeline([PowerCut(0.0, 1.0, PowerCutMode.UNDERVOLTAGE)], 0), 0)
    app.fault(EmcyCode.DC_LINK_UNDER_VOLTAGE)
    assert app.state is State.FAULT and app.demand() == 0
    assert app.error_register == ErrorRegister.GENERIC | ErrorRegister.VOLTAGE
    app.apply_controlword(0x80)  # fault reset while the cause is present: refused
    assert app.state is State.FAULT
    faults.update(FaultTimeline([], 0), 0)
    app.apply_controlword(0x00)
    app.apply_controlword(0x80)  # rising edge of bit 7, no cause: transition 15
    assert app.state is State.SWITCH_ON_DISABLED
    assert app.error_code == 0 and app.error_register == 0
    codes = [EMCY_FRAME.unpack(data)[0] for _, data in sent.frames]
    assert codes == [EmcyCode.DC_LINK_UNDER_VOLTAGE, EmcyCode.NO_ERROR]
