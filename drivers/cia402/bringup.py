"""Bring-up and orderly shutdown of one CiA 402 drive through ``canopen``'s SDO and NMT services.

Every step is an INFO event and is bounded by a timeout; a timeout raises
:class:`~drivers.errors.BringUpTimeout` naming the node and the step. Not RT-safe:
these run before and after the cyclic loop, with a ``canopen`` Notifier reading the bus.

Lockstep note: on the in-process virtual bus, simulated time only moves through
frame chains while this runs (an SDO request and its response), so every wait
here is a wait for a frame — an SDO round trip or the boot-up message — never a
wait for time to pass. That is why the state machine is driven by SDO writes of
0x6040 and SDO reads of 0x6041 rather than RPDOs, which need SYNC.
"""

from __future__ import annotations

import configparser
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

import can
import canopen
from canopen.objectdictionary import ObjectDictionary

from cia402 import objects
from cia402.objects import Command, Mode, NmtCommand, ODVar, State, StatusBit
from drivers.cia402.listener import BusOffWatch
from drivers.cia402.safe_stop import StopClock, WallClock
from drivers.cia402.settings import DriveSettings, JointConfig, interpolation_period
from drivers.cia402.units import JointUnits
from drivers.errors import (
    BringUpError,
    BringUpTimeout,
    MappingMismatchError,
    SdoAbortError,
    UnitError,
)
from drivers.events import EventSink, Level

#: canopen raises SdoCommunicationError both for a timeout and for a malformed reply.
_SDO_TIMEOUT_TEXT: Final = "No SDO response received"
#: Abort codes meaning "this object or sub-index does not exist".
_ABSENT: Final = (0x06020000, 0x06090011)
#: Wall-clock wait for the Notifier thread to report a restart, per period polled (bus-off), s.
_RESTART_GRACE_S: Final = 0.001


@dataclass(frozen=True)
class PdoLayout:
    """One PDO as the driver maps it.

    :param name: ``"RPDO1"``, ``"TPDO1"`` or ``"TPDO2"``.
    :param communication: index of its communication record (0x1400 / 0x1800 / 0x1801).
    :param mapping: index of its mapping record (0x1600 / 0x1A00 / 0x1A01).
    :param cob_id: its COB-ID.
    :param entries: the mapped objects, in order.
    """

    name: str
    communication: int
    mapping: int
    cob_id: int
    entries: tuple[ODVar, ...]


def pdo_layouts(node_id: int, tpdo2: bool) -> tuple[PdoLayout, ...]:
    """The PDOs of DESIGN.md's CAN defaults for one node.

    :param node_id: CANopen node id.
    :param tpdo2: include TPDO2 (velocity actual).
    """
    layouts = [
        PdoLayout(
            "RPDO1",
            objects.RPDO_COMM_BASE,
            objects.RPDO_MAP_BASE,
            objects.COB_RPDO1 + node_id,
            objects.RPDO1_ENTRIES,
        ),
        PdoLayout(
            "TPDO1",
            objects.TPDO_COMM_BASE,
            objects.TPDO_MAP_BASE,
            objects.COB_TPDO1 + node_id,
            objects.TPDO1_ENTRIES,
        ),
    ]
    if tpdo2:
        layouts.append(
            PdoLayout(
                "TPDO2",
                objects.TPDO_COMM_BASE + 1,
                objects.TPDO_MAP_BASE + 1,
                objects.COB_TPDO2 + node_id,
                objects.TPDO2_ENTRIES,
            )
        )
    return tuple(layouts)


def _cob_id_var(layout: PdoLayout) -> ODVar:
    return ODVar(layout.communication, objects.PDO_COMM_COB_ID, "<I", f"{layout.name} COB-ID")


def _transmission_var(layout: PdoLayout) -> ODVar:
    return ODVar(
        layout.communication,
        objects.PDO_COMM_TRANSMISSION_TYPE,
        "<B",
        f"{layout.name} transmission type",
    )


def _mapping_var(layout: PdoLayout, slot: int) -> ODVar:
    name = f"{layout.name} mapped objects" if slot == 0 else f"{layout.name} mapping {slot}"
    return ODVar(layout.mapping, slot, "<B" if slot == 0 else "<I", name)


class NodeSteps:
    """The SDO and NMT steps of one node, each logged and bounded.

    :param node: the ``canopen.RemoteNode`` (already added to a started network).
    :param settings: timeouts and periods.
    :param events: where each step is reported.
    """

    def __init__(
        self, node: canopen.RemoteNode, settings: DriveSettings, events: EventSink
    ) -> None:
        self.node = node
        self.node_id = int(node.id or 0)
        self.settings = settings
        self.events = events
        self.name = f"cia402.node{self.node_id}"
        #: what a send refused by the bus (bus-off) waits on; the group sets the loop's clock
        self.clock: StopClock = WallClock()
        #: the controller's bus-off reports; the group sets the one its Notifier feeds
        self.bus_state = BusOffWatch()
        self._bootup = threading.Event()
        node.nmt.add_heartbeat_callback(self._on_heartbeat)

    def _on_heartbeat(self, state: int) -> None:
        # Runs on the Notifier thread: only set a flag, report from the caller's thread.
        if state == objects.NmtState.BOOT_UP:
            self._bootup.set()

    def info(self, text: str) -> None:
        """Report a step at INFO level."""
        self.events.event(Level.INFO, self.name, text)

    # --- SDO ----------------------------------------------------------------------
    def read(self, var: ODVar) -> int:
        """SDO upload of one object.

        :raises BringUpTimeout: no SDO response within ``sdo_timeout_s``.
        :raises BringUpError: SDO abort, malformed reply, or send failure.
        """
        step = f"read {var.label()}"
        data = self._transfer(step, lambda: self.node.sdo.upload(var.index, var.subindex), var)
        if len(data) < var.size:
            raise BringUpError(
                self.node_id, step, f"{len(data)} bytes returned, expected {var.size}"
            )
        value: int = struct.unpack_from(var.fmt, data)[0]
        return value

    def write(self, var: ODVar, value: int) -> None:
        """SDO download of one object.

        :raises BringUpTimeout: no SDO response within ``sdo_timeout_s``.
        :raises BringUpError: SDO abort, malformed reply, or send failure.
        """
        step = f"write {var.label()} = 0x{value:X}"
        try:
            data = struct.pack(var.fmt, value)
        except struct.error as exc:
            raise BringUpError(self.node_id, step, f"value out of range: {exc}") from exc

        def download() -> bytes:
            self.node.sdo.download(var.index, var.subindex, data)
            return b""

        self._transfer(step, download, var, value)

    def _transfer(
        self,
        step: str,
        action: Callable[[], bytes],
        var: ODVar | None = None,
        value: int | None = None,
    ) -> bytes:
        """Run one SDO or NMT ``action``; a send the bus refuses is retried, and so is a reply
        lost while the controller reported bus-off, once it has restarted (:meth:`_after_bus_off`).

        :raises SdoAbortError: the drive aborted the transfer of ``var``.
        :raises BringUpTimeout: no SDO response within ``sdo_timeout_s``.
        :raises BringUpError: a bad SDO response, or the bus refused frames or stayed off too long.
        """
        deadline: int | None = None
        seen = self.bus_state.bus_offs
        while True:
            try:
                return action()
            except canopen.SdoAbortedError as exc:
                if var is None:
                    raise BringUpError(self.node_id, step, f"SDO abort {exc}") from exc
                raise SdoAbortError(
                    self.node_id,
                    step,
                    f"SDO abort {exc}",
                    index=var.index,
                    subindex=var.subindex,
                    code=int(exc.code),
                    value=value,
                ) from exc
            except canopen.SdoCommunicationError as exc:
                if str(exc) != _SDO_TIMEOUT_TEXT:
                    raise BringUpError(self.node_id, step, f"bad SDO response: {exc}") from exc
                if not self._bus_off_since(seen):
                    raise BringUpTimeout(
                        self.node_id, step, self.settings.sdo_timeout_s, "SDO response"
                    ) from exc
                deadline = self._after_bus_off(step, deadline)
                seen = self.bus_state.bus_offs
            except can.CanError as exc:
                deadline = self._wait_for_bus(step, exc, deadline)

    def _wait_for_bus(self, step: str, exc: can.CanError, deadline: int | None) -> int:
        """A send was refused (bus-off): wait one period on the clock and retry, for at most
        ``safe_stop_timeout_s`` from the first refusal (the safe stop's bound).

        :raises BringUpError: the bus still refuses frames at the bound.
        """
        settings = self.settings
        now = self.clock.now_ns()
        if deadline is None:
            deadline = now + round(settings.safe_stop_timeout_s * 1e9)
            self.events.event(
                Level.WARN,
                self.name,
                f"{step}: CAN send failed ({exc}): retrying for up to "
                f"{settings.safe_stop_timeout_s:g} s",
            )
        if now >= deadline:
            off = " (the CAN controller reported bus-off)" if self.bus_state.bus_offs else ""
            raise BringUpError(
                self.node_id,
                step,
                f"CAN send failed for {settings.safe_stop_timeout_s:g} s{off}: {exc}",
            ) from exc
        self.clock.sleep_until(min(deadline, now + round(settings.period_s * 1e9)))
        return deadline

    def _bus_off_since(self, seen: int) -> bool:
        """Whether the controller reported bus-off after ``seen`` reports, or is still off."""
        state = self.bus_state
        return state.off or state.bus_offs != seen

    def _after_bus_off(self, step: str, deadline: int | None) -> int:
        """A reply went missing while the controller reported bus-off (SocketCAN says so only
        by error frame; the sends went through): wait for the restart, polling each period on
        the clock, for at most ``safe_stop_timeout_s`` from the first report in this step; the
        caller then sends the step again.

        :raises BringUpError: ``bus-off: ...`` when the controller does not restart in time.
        """
        settings = self.settings
        clock = self.clock
        bound = settings.safe_stop_timeout_s
        now = clock.now_ns()
        if deadline is None:
            deadline = now + round(bound * 1e9)
        self.events.event(
            Level.WARN,
            self.name,
            f"{step}: no reply while the CAN controller reported bus-off: waiting for its "
            f"restart (at most {bound:g} s from the first report), then sending again",
        )
        period = round(settings.period_s * 1e9)
        while not self.bus_state.wait_restart(_RESTART_GRACE_S):
            if now >= deadline:
                raise BringUpError(
                    self.node_id,
                    step,
                    f"bus-off: the CAN controller reported bus-off and did not restart within "
                    f"{bound:g} s (check wiring, termination and bit rate; on SocketCAN set "
                    "restart-ms)",
                )
            now = clock.sleep_until(min(deadline, now + period))
        self.info(f"{step}: the CAN controller restarted: sending again")
        return deadline

    def await_value(self, var: ODVar, wanted: str, accept: Callable[[int], bool]) -> int:
        """Read ``var`` until ``accept(value)`` holds, for at most ``step_timeout_s``.

        Each read is one SDO round trip, so this waits on the bus, not on a spin.

        :param wanted: what is awaited, for the timeout's message.
        :raises BringUpTimeout: when it does not hold in time.
        """
        deadline = time.monotonic() + self.settings.step_timeout_s
        while True:
            value = self.read(var)
            if accept(value):
                return value
            if time.monotonic() > deadline:
                raise BringUpTimeout(
                    self.node_id,
                    f"await {wanted} (last {var.name} 0x{value:X})",
                    self.settings.step_timeout_s,
                    wanted,
                )

    # --- frames without a reply ---------------------------------------------------
    def send_frame(self, step: str, send: Callable[[], object]) -> None:
        """Send one frame that has no reply (NMT, the host's heartbeat).

        :raises BringUpError: when the frame cannot be sent (a bus-off is waited out first).
        """
        def action() -> bytes:
            send()
            return b""

        self._transfer(step, action)

    def nmt(self, command: NmtCommand) -> None:
        """Send one NMT command to this node.

        :raises BringUpError: when the frame cannot be sent (a bus-off is waited out first).
        """
        self.send_frame(
            f"NMT {command.name.lower()}", lambda: self.node.nmt.send_command(int(command))
        )

    def reset_communication(self) -> None:
        """NMT reset communication, then wait for the boot-up message.

        :raises BringUpTimeout: ``node N: no boot-up within S s``.
        """
        deadline: int | None = None
        seen = self.bus_state.bus_offs
        while True:
            self._bootup.clear()
            self.info("NMT reset communication")
            self.nmt(NmtCommand.RESET_COMMUNICATION)
            if self._bootup.wait(self.settings.bootup_timeout_s):
                break
            if not self._bus_off_since(seen):
                raise BringUpTimeout(self.node_id, "boot-up", self.settings.bootup_timeout_s)
            deadline = self._after_bus_off("boot-up", deadline)
            seen = self.bus_state.bus_offs
        self.info("boot-up received")

    # --- state machine -----------------------------------------------------------
    def command(self, command: Command, wanted: State) -> None:
        """Write the controlword, then wait for the statusword to show ``wanted``.

        :raises BringUpTimeout: when the state is not reached within ``step_timeout_s``.
        """
        self.info(f"controlword 0x{int(command):04X}, awaiting '{wanted.label}'")
        self.write(objects.CONTROLWORD, int(command))
        self.await_value(
            objects.STATUSWORD,
            f"'{wanted.label}'",
            lambda sw: objects.decode_state(sw) is wanted,
        )


def load_dictionary(settings: DriveSettings, node_id: int) -> ObjectDictionary:
    """The object dictionary of one node: the vendor EDS when configured, else the built-in one.

    :raises BringUpError: when the EDS cannot be read (step ``load EDS``).
    """
    from drivers.cia402.dictionary import builtin_dictionary

    if settings.eds_path is None:
        return builtin_dictionary()
    try:
        return canopen.import_od(settings.eds_path, node_id)
    except (
        OSError,
        ValueError,
        KeyError,
        configparser.Error,
        canopen.ObjectDictionaryError,
    ) as exc:
        raise BringUpError(node_id, "load EDS", f"{settings.eds_path}: {exc}") from exc


@dataclass(frozen=True)
class DriveFacts:
    """What bring-up learned about one drive.

    :param node_id: CANopen node id.
    :param device_type: 0x1000.
    :param supported_modes: 0x6502.
    :param rated_torque_mNm: 0x6076, mN·m.
    :param max_torque_permille: the value written to 0x6072, ‰.
    """

    node_id: int
    device_type: int
    supported_modes: int
    rated_torque_mNm: int
    max_torque_permille: int


def configure(steps: NodeSteps, joint: JointConfig) -> DriveFacts:
    """Everything before NMT start: reset, checks, mode, PDO mapping, torque, periods.

    Leaves the node pre-operational with its power stage untouched.

    :raises BringUpTimeout: when a step gets no answer in time.
    :raises MappingMismatchError: when a PDO mapping reads back differently.
    :raises BringUpError: when a check fails or the drive refuses a write.
    """
    node = steps.node_id
    settings = steps.settings
    steps.reset_communication()

    device_type = steps.read(objects.DEVICE_TYPE)
    if device_type & 0xFFFF != objects.DEVICE_PROFILE_402:
        raise BringUpError(
            node,
            f"check {objects.DEVICE_TYPE.label()}",
            f"0x{device_type:08X} is device profile {device_type & 0xFFFF}, not 402",
        )
    steps.info(f"device type 0x{device_type:08X} (CiA 402)")

    supported = steps.read(objects.SUPPORTED_DRIVE_MODES)
    if not supported & Mode.CYCLIC_SYNC_TORQUE.supported_bit:
        raise BringUpError(
            node,
            f"check {objects.SUPPORTED_DRIVE_MODES.label()}",
            f"0x{supported:08X} does not announce cyclic synchronous torque (bit 9)",
        )
    steps.info(f"supported drive modes 0x{supported:08X} include cyclic synchronous torque")

    steps.info("modes of operation = 10 (cyclic synchronous torque)")
    steps.write(objects.MODES_OF_OPERATION, Mode.CYCLIC_SYNC_TORQUE)
    steps.await_value(
        objects.MODES_OF_OPERATION_DISPLAY,
        "mode display 10",
        lambda mode: mode == Mode.CYCLIC_SYNC_TORQUE,
    )

    for layout in pdo_layouts(node, settings.tpdo2):
        map_pdo(steps, layout)
        verify_pdo(steps, layout)
    if not settings.tpdo2:
        disable_pdo(steps, "TPDO2", objects.TPDO_COMM_BASE + 1)

    rated = steps.read(objects.RATED_TORQUE)
    if rated <= 0:
        raise BringUpError(node, f"read {objects.RATED_TORQUE.label()}", "rated torque is 0 mN·m")
    steps.info(f"motor rated torque {rated} mN·m")
    units = JointUnits(
        joint.counts_per_rev, joint.gear_ratio, joint.sign, joint.offset, rated, joint.efficiency
    )
    try:
        max_permille = units.max_torque_permille(joint.torque_limit)
    except UnitError as exc:
        raise BringUpError(node, f"write {objects.MAX_TORQUE.label()}", str(exc)) from exc
    steps.info(f"max torque {max_permille} ‰ (joint torque limit {joint.torque_limit} N·m)")
    steps.write(objects.MAX_TORQUE, max_permille)

    value, exponent = interpolation_period(settings.period_s)
    steps.info(f"interpolation period {value}e{exponent} s")
    steps.write(objects.INTERPOLATION_PERIOD_VALUE, value)
    steps.write(objects.INTERPOLATION_PERIOD_INDEX, exponent)

    steps.info(f"heartbeat producer {settings.heartbeat_ms} ms")
    steps.write(objects.HEARTBEAT_PRODUCER, settings.heartbeat_ms)

    steps.info("target torque = 0")
    steps.write(objects.TARGET_TORQUE, 0)
    return DriveFacts(node, device_type, supported, rated, max_permille)


def map_pdo(steps: NodeSteps, layout: PdoLayout) -> None:
    """Map one PDO by the standard sequence (CiA 301 §7.5.2.36).

    Disable the COB-ID (bit 31), set transmission type 1 (synchronous), clear the
    entry count, write the entries, set the count, enable the COB-ID.
    """
    steps.info(
        f"map {layout.name} at COB-ID 0x{layout.cob_id:03X}: "
        + ", ".join(f"0x{var.index:04X}" for var in layout.entries)
    )
    cob_var = _cob_id_var(layout)
    no_rtr = steps.read(cob_var) & objects.PDO_COB_ID_NO_RTR
    steps.write(cob_var, layout.cob_id | no_rtr | objects.PDO_COB_ID_INVALID)
    steps.write(_transmission_var(layout), objects.TRANSMISSION_TYPE_SYNC)
    steps.write(_mapping_var(layout, 0), 0)
    for slot, var in enumerate(layout.entries, start=1):
        steps.write(_mapping_var(layout, slot), var.mapping_entry)
    steps.write(_mapping_var(layout, 0), len(layout.entries))
    steps.write(cob_var, layout.cob_id | no_rtr)


def verify_pdo(steps: NodeSteps, layout: PdoLayout) -> None:
    """Read one PDO's configuration back and compare it with ``layout``.

    :raises MappingMismatchError: on the first difference.
    """
    node = steps.node_id
    cob = steps.read(_cob_id_var(layout))
    if cob & objects.PDO_COB_ID_INVALID or cob & 0x7FF != layout.cob_id:
        raise MappingMismatchError(
            node, layout.name, f"COB-ID reads 0x{cob:08X}, expected 0x{layout.cob_id:03X} enabled"
        )
    transmission = steps.read(_transmission_var(layout))
    if transmission != objects.TRANSMISSION_TYPE_SYNC:
        raise MappingMismatchError(
            node, layout.name, f"transmission type reads {transmission}, expected 1"
        )
    count = steps.read(_mapping_var(layout, 0))
    if count != len(layout.entries):
        raise MappingMismatchError(
            node, layout.name, f"{count} mapped objects, expected {len(layout.entries)}"
        )
    for slot, var in enumerate(layout.entries, start=1):
        entry = steps.read(_mapping_var(layout, slot))
        if entry != var.mapping_entry:
            raise MappingMismatchError(
                node,
                layout.name,
                f"entry {slot}: wrote 0x{var.mapping_entry:08X}, read 0x{entry:08X}",
            )
    steps.info(f"{layout.name} mapping verified")


def disable_pdo(steps: NodeSteps, name: str, communication: int) -> None:
    """Set bit 31 of a PDO's COB-ID so the drive does not send it; absent PDOs are skipped."""
    cob_var = ODVar(communication, objects.PDO_COMM_COB_ID, "<I", f"{name} COB-ID")
    try:
        cob = steps.read(cob_var)
    except BringUpError as exc:
        cause = exc.__cause__
        if isinstance(cause, canopen.SdoAbortedError) and cause.code in _ABSENT:
            steps.info(f"{name} not present")
            return
        raise
    if not cob & objects.PDO_COB_ID_INVALID:
        steps.info(f"disable {name} (not configured)")
        steps.write(cob_var, cob | objects.PDO_COB_ID_INVALID)


def beat_after_arming(steps: NodeSteps, beat: Callable[[], object]) -> None:
    """Send the host's heartbeat once, after every drive's consumer (0x1016) is armed and
    before any drive is enabled.

    A CiA 301 consumer watches from the first heartbeat it receives after it was configured,
    and CiA 301 gives the drive no object to say it has; the periodic task's next beat may be
    up to a host period away, while the drives are enabled a few SDO round trips after the
    last consumer is armed (3 ms on the lockstep rig). So without this beat a drive could run
    enabled and unwatched until then: a host that died meanwhile would leave it holding its
    torque. The beat is queued before the next SDO request on the same bus, and every drive
    answers at least four SDO requests before its 'enable operation'.

    :param steps: any node's steps (for the bus-off wait of a refused send).
    :param beat: sends one heartbeat frame (:meth:`HostHeartbeat.beat_now
        <drivers.cia402.host_heartbeat.HostHeartbeat.beat_now>`).
    :raises BringUpError: the bus refused the frame for ``safe_stop_timeout_s``.
    """
    steps.send_frame("host heartbeat after the consumers were armed", beat)


def start(steps: NodeSteps) -> None:
    """NMT start, then the state machine to 'operation enabled' (0x06 → 0x07 → 0x0F).

    A drive found in 'fault' is reset first by a rising edge of controlword bit 7.

    :raises BringUpTimeout: when a state is not reached within ``step_timeout_s``.
    :raises BringUpError: when the drive refuses a write.
    """
    steps.info("NMT start")
    steps.nmt(NmtCommand.START)
    statusword = steps.read(objects.STATUSWORD)
    if statusword & StatusBit.FAULT:
        steps.info(f"statusword 0x{statusword:04X} shows a fault: fault reset")
        steps.write(objects.CONTROLWORD, Command.DISABLE_VOLTAGE)
        steps.write(objects.CONTROLWORD, Command.FAULT_RESET)
        steps.await_value(objects.STATUSWORD, "fault cleared", lambda sw: not sw & StatusBit.FAULT)
    steps.command(Command.SHUTDOWN, State.READY_TO_SWITCH_ON)
    steps.command(Command.SWITCH_ON, State.SWITCHED_ON)
    steps.command(Command.ENABLE_OPERATION, State.OPERATION_ENABLED)
    steps.info("operation enabled")
