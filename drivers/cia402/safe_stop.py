"""The safe stop of every drive on one bus: RPDO disable first, then SDO confirmation per node.

DESIGN.md "Drive-side protection": the stop never leaves a drive whose bus works in
'operation enabled'. In order:

1. RPDO disable: RPDO1 with controlword quick stop (0x0002) and zero torque to every drive,
   then a SYNC (the RPDO is synchronous), for :data:`RPDO_ROUNDS` consecutive periods that all
   went out. A round in which a send failed (bus-off) does not count: the rounds restart once
   the bus takes frames again.
2. SDO confirmation, all nodes at once, each its own sequence: target torque 0, controlword
   disable voltage (0x0000), statusword read until the power stage is off. Each request is
   retried up to ``attempts`` times on a missing or garbled reply (a lost 0x58x frame); an
   attempt that ran while the bus was down (send failure, bus-off error frame) is not counted.
   A write that stays unanswered or is refused (SDO abort) does not end the sequence: the
   next steps are still sent; only the statusword read confirms. A refused or unanswered
   statusword read ends the node unconfirmed. A node that never answers is reported silent
   and does not hold up the others. The reply timeout is the stop's own (short) one, so that
   all attempts of all steps fit in ``timeout_ns``.
3. NMT pre-operational to each node once its sequence ended (unconfirmed: in pre-operational
   a drive takes no RPDO, so no later frame can command torque).

A bus-off is waited out and the RPDO rounds resent when it ends (a send succeeds again or a
SocketCAN "restarted" error frame arrives). Everything is bounded by ``timeout_ns`` on the
caller's clock: on the lockstep rig the waits advance simulated time (deterministic), in real
time they wait for frames on the wall clock. The caller's thread reads the bus directly.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Final, Protocol

import can

from cia402 import objects
from cia402.frames import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED
from cia402.objects import Command, NmtCommand, ODVar, State
from drivers.cia402 import codec, sdo_expedited
from drivers.events import EventSink, Level

#: Consecutive periods of RPDO disable that must all have gone out before the SDO phase.
RPDO_ROUNDS: Final = 3
#: States in which the drive's power stage is off.
DISABLED_STATES: Final = frozenset(
    {State.SWITCH_ON_DISABLED, State.NOT_READY_TO_SWITCH_ON, State.READY_TO_SWITCH_ON, State.FAULT}
)
_NAME: Final = "cia402.safe_stop"


class StopClock(Protocol):
    """What the stop needs of a clock (``psmc_hil.clock.Clock`` has it). Integer ns."""

    kind: str

    def now_ns(self) -> int: ...

    def sleep_until(self, deadline_ns: int) -> int: ...


class WallClock:
    """``time.monotonic_ns`` for callers that have no clock of their own (tests, tools)."""

    kind = "realtime"

    def now_ns(self) -> int:
        """Monotonic time, ns."""
        return time.monotonic_ns()

    def sleep_until(self, deadline_ns: int) -> int:
        """Sleep until ``deadline_ns``; returns the wake-up, ns."""
        pause = deadline_ns - time.monotonic_ns()
        if pause > 0:
            time.sleep(pause / 1e9)
        return time.monotonic_ns()


@dataclass(frozen=True)
class StopSettings:
    """Bounds of one safe stop.

    :param period_ns: time between RPDO rounds (the loop's period), ns.
    :param sdo_timeout_ns: wait for one SDO reply, ns.
    :param attempts: SDO requests per step before the node counts as not confirmed, ≥ 1.
    :param timeout_ns: the whole stop, bus-off waits included, ns.
    """

    period_ns: int
    sdo_timeout_ns: int
    attempts: int
    timeout_ns: int


@dataclass(frozen=True)
class NodeOutcome:
    """What the stop achieved on one node.

    :param node_id: CANopen node id.
    :param confirmed: the statusword read back by SDO shows the power stage off.
    :param text: one line for ``/events`` and the run's last lines.
    """

    node_id: int
    confirmed: bool
    text: str


@dataclass(frozen=True)
class _Step:
    label: str
    var: ODVar
    value: int | None  # None: an upload


_STEPS: Final = (
    _Step("target torque 0", objects.TARGET_TORQUE, 0),
    _Step("controlword 0x0000 (disable voltage)", objects.CONTROLWORD, Command.DISABLE_VOLTAGE),
    _Step("statusword", objects.STATUSWORD, None),
)


@dataclass
class _Node:
    node_id: int
    rpdo1_cob: int
    step: int = 0
    attempt: int = 0
    sent_at_ns: int | None = None
    not_before_ns: int = 0
    sent_epoch: int = 0
    answered: bool = False
    done: bool = False
    outcome: NodeOutcome | None = None
    last_controlword: int | None = None
    last_controlword_by: str = ""
    refusals: list[str] = field(default_factory=list)


class _Bus:
    """Sends and receives of the stop, tracking whether the bus takes frames."""

    def __init__(self, bus: can.BusABC, clock: StopClock) -> None:
        self._bus = bus
        self._clock = clock
        self._lockstep = clock.kind == "simulated"
        #: bumped each time the bus is found down: attempts of an older epoch do not count
        self.epoch = 0
        self.down = False
        self.restarted = False

    def send(self, cob_id: int, data: bytes | bytearray) -> bool:
        try:
            self._bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
        except can.CanError:
            self._went_down()
            return False
        if self.down:
            self.down = False
            self.restarted = True
        return True

    def _went_down(self) -> None:
        if not self.down:
            self.down = True
            self.epoch += 1

    def next_frame(self, until_ns: int) -> can.Message | None:
        """The next frame received before ``until_ns``, or ``None`` once that time is reached."""
        clock = self._clock
        while True:
            now = clock.now_ns()
            if now >= until_ns:  # first: on a full bus there is always another frame
                return None
            if self._lockstep:
                msg = self._recv(0.0)
                if msg is None:
                    clock.sleep_until(until_ns)
                    continue
            else:
                msg = self._recv((until_ns - now) / 1e9)
                if msg is None:
                    continue
            if msg.is_error_frame:
                if msg.arbitration_id & CAN_ERR_BUSOFF:
                    self._went_down()
                elif msg.arbitration_id & CAN_ERR_RESTARTED and self.down:
                    self.down = False
                    self.restarted = True
                continue
            return msg

    def _recv(self, timeout: float) -> can.Message | None:
        try:
            return self._bus.recv(timeout)
        except can.CanError:
            self._went_down()
            return None


class SafeStop:
    """One run of the stop sequence over ``nodes`` (node id, RPDO1 COB-ID), in that order.

    :param bus: the open bus; the caller's thread reads it (no Notifier may run).
    :param nodes: the drives to stop.
    :param sync_message: the SYNC frame that applies the RPDOs.
    :param clock: the caller's clock (simulated in lockstep).
    :param settings: the bounds.
    :param events: where each node's outcome is reported.
    """

    def __init__(
        self,
        bus: can.BusABC,
        nodes: Sequence[tuple[int, int]],
        sync_message: can.Message,
        clock: StopClock,
        settings: StopSettings,
        events: EventSink,
    ) -> None:
        self._io = _Bus(bus, clock)
        self._nodes = [_Node(node_id, cob) for node_id, cob in nodes]
        self._sync = sync_message
        self._clock = clock
        self._settings = settings
        self._events = events
        self._rpdo = bytearray(4)
        codec.encode_rpdo1(Command.QUICK_STOP, 0, self._rpdo)

    def run(self) -> list[NodeOutcome]:
        """Stop every node; one outcome per node, in order. Never raises for a dead bus."""
        clock = self._clock
        deadline = clock.now_ns() + self._settings.timeout_ns
        self._info(
            f"safe stop of node(s) {', '.join(str(n.node_id) for n in self._nodes)}: RPDO "
            f"quick stop with zero torque, then SDO confirmation "
            f"(bounded by {self._settings.timeout_ns / 1e9:g} s)"
        )
        self._rpdo_rounds(deadline)
        while not all(node.done for node in self._nodes) and clock.now_ns() < deadline:
            if self._io.restarted:
                self._io.restarted = False
                self._info("the bus takes frames again: RPDO disable resent")
                self._rpdo_rounds(deadline)
            self._send_requests()
            wake = self._next_wake(deadline)
            msg = self._io.next_frame(wake)
            if msg is not None:
                self._on_frame(msg)
            self._expire_requests()
        for node in self._nodes:
            if not node.done:
                self._finish(node, self._unconfirmed(node, "stop timeout reached"))
        return [node.outcome for node in self._nodes if node.outcome is not None]

    # --- phase 1 ----------------------------------------------------------------------
    def _rpdo_rounds(self, deadline: int) -> None:
        """RPDO disable until :data:`RPDO_ROUNDS` consecutive rounds went out (or the deadline)."""
        clock = self._clock
        period = self._settings.period_ns
        good = 0
        while good < RPDO_ROUNDS and clock.now_ns() < deadline:
            ok = True
            for node in self._nodes:
                if node.done:
                    continue
                if self._io.send(node.rpdo1_cob, self._rpdo):
                    node.last_controlword = Command.QUICK_STOP
                    node.last_controlword_by = "RPDO"
                else:
                    ok = False
            ok = self._io.send(self._sync.arbitration_id, b"") and ok
            good = good + 1 if ok else 0
            until = clock.now_ns() + period
            while (msg := self._io.next_frame(until)) is not None:
                self._on_frame(msg)
        self._io.restarted = False

    # --- phase 2 ----------------------------------------------------------------------
    def _send_requests(self) -> None:
        now = self._clock.now_ns()
        for node in self._nodes:
            if node.done or node.sent_at_ns is not None or now < node.not_before_ns:
                continue
            if node.step >= len(_STEPS):  # never expected: every path ends on the last step
                self._finish(node, self._unconfirmed(node, "stop sequence ended unconfirmed"))
                continue
            step = _STEPS[node.step]
            if step.value is None:
                data = sdo_expedited.upload_request(step.var)
            else:
                data = sdo_expedited.download_request(step.var, step.value)
            if self._io.send(objects.COB_SDO_RX + node.node_id, data):
                node.sent_at_ns = self._clock.now_ns()
                node.sent_epoch = self._io.epoch
                node.attempt += 1
            elif self._io.down:
                return  # wait for the bus (next_frame until the next wake-up)

    def _next_wake(self, deadline: int) -> int:
        wake = deadline
        if self._io.down:
            wake = min(wake, self._clock.now_ns() + self._settings.period_ns)
        for node in self._nodes:
            if node.sent_at_ns is not None:
                wake = min(wake, node.sent_at_ns + self._settings.sdo_timeout_ns)
            elif not node.done and not self._io.down:  # its next request is due then
                wake = min(wake, max(node.not_before_ns, self._clock.now_ns()))
        return wake

    def _expire_requests(self) -> None:
        now = self._clock.now_ns()
        for node in self._nodes:
            sent = node.sent_at_ns
            if sent is None or now < sent + self._settings.sdo_timeout_ns:
                continue
            node.sent_at_ns = None
            if node.sent_epoch != self._io.epoch or self._io.down:
                node.attempt -= 1  # the bus was down meanwhile: the drive never saw it
            elif node.attempt >= self._settings.attempts:
                step = _STEPS[node.step]
                missing = f"no SDO reply to {step.label} after {node.attempt} attempts"
                if step.value is None:  # only the statusword read decides "confirmed"
                    self._finish(node, self._unconfirmed(node, missing))
                else:  # a write went unanswered: the disable is still sent (unconfirmed)
                    node.refusals.append(missing)
                    self._advance(node)

    def _on_frame(self, msg: can.Message) -> None:
        if msg.is_extended_id or msg.is_remote_frame:
            return
        offset = msg.arbitration_id - objects.COB_SDO_TX
        for node in self._nodes:
            if node.node_id == offset and node.sent_at_ns is not None and not node.done:
                self._on_reply(node, msg.data)
                return

    def _on_reply(self, node: _Node, data: bytearray) -> None:
        step = _STEPS[node.step]
        reply = sdo_expedited.parse_reply(data, step.var, step.value is None)
        if reply is None:
            return  # garbled or stale: the request times out and is sent again
        node.sent_at_ns = None
        node.answered = True
        if reply.abort_code is not None:
            refusal = f"{step.label} refused (SDO abort 0x{reply.abort_code:08X})"
            if step.value is None:  # the statusword, the only confirmation, is refused
                self._finish(node, self._unconfirmed(node, refusal))
                return
            node.refusals.append(refusal)
            self._advance(node)
            return
        if step.value is None:
            assert reply.value is not None
            state = objects.decode_state(reply.value)
            if state in DISABLED_STATES:
                self._finish(
                    node,
                    NodeOutcome(
                        node.node_id,
                        True,
                        f"node {node.node_id}: disabled, confirmed by SDO 0x6041 = "
                        f"0x{reply.value:04X} ({state.label}); last controlword "
                        f"0x{node.last_controlword or 0:04X} sent by {node.last_controlword_by}"
                        + "".join(f"; {refusal}" for refusal in node.refusals),
                    ),
                )
                return
            # The drive answers but is not off yet: read again one period later.
            node.attempt = 0
            node.not_before_ns = self._clock.now_ns() + self._settings.period_ns
            return
        if step.var == objects.CONTROLWORD:
            node.last_controlword = step.value
            node.last_controlword_by = "SDO"
        self._advance(node)

    def _advance(self, node: _Node) -> None:
        node.step += 1
        node.attempt = 0

    # --- results ----------------------------------------------------------------------
    def _unconfirmed(self, node: _Node, why: str) -> NodeOutcome:
        if node.last_controlword is None:
            sent = "no controlword reached the bus (bus down)"
        else:
            sent = (
                f"last controlword 0x{node.last_controlword:04X} sent by "
                f"{node.last_controlword_by}"
            )
        kind = "not confirmed" if node.answered else "silent"
        refused = f"; {'; '.join(node.refusals)}" if node.refusals else ""
        text = f"node {node.node_id}: {kind} ({why}), {sent}{refused}"
        return NodeOutcome(node.node_id, False, text)

    def _finish(self, node: _Node, outcome: NodeOutcome) -> None:
        node.done = True
        node.sent_at_ns = None
        node.outcome = outcome
        if self._io.send(objects.COB_NMT, bytes((NmtCommand.ENTER_PRE_OPERATIONAL, node.node_id))):
            text = f"{outcome.text}; NMT pre-operational sent"
        else:
            text = f"{outcome.text}; NMT pre-operational not sent (bus down)"
        node.outcome = NodeOutcome(outcome.node_id, outcome.confirmed, text)
        level = Level.INFO if outcome.confirmed else Level.ERROR
        self._events.event(level, _NAME, text)

    def _info(self, text: str) -> None:
        self._events.event(Level.INFO, _NAME, text)


def run_safe_stop(
    bus: can.BusABC,
    nodes: Sequence[tuple[int, int]],
    sync_message: can.Message,
    clock: StopClock,
    settings: StopSettings,
    events: EventSink,
) -> list[NodeOutcome]:
    """:class:`SafeStop` once; see the module docstring."""
    return SafeStop(bus, nodes, sync_message, clock, settings, events).run()

