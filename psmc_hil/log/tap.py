"""A python-can bus that logs every frame it carries, both ways (DESIGN.md "Logging is a tap").

:class:`TappedBus` wraps any ``can.BusABC`` and hands each frame to a logger
(:class:`FrameLog`, e.g. ``psmc_hil.log.writer.McapLogger``) on its way through;
everything else (filters, state, fileno, periodic sending, shutdown) goes to the
wrapped bus. ``canopen.Network(bus=TappedBus(...))`` works as with the bare bus.

Time stamps (ns, the log time of the frame):

- sent frames: ``now_ns()`` taken when the frame is handed to the bus (before ``send``
  returns; logged only when ``send`` succeeds). In lockstep ``now_ns`` is the medium's
  simulated clock.
- received frames, ``rx_stamp="frame"`` (default): the frame's own ``Message.timestamp``
  (float seconds, python-can's convention) converted to integer ns. On the lockstep
  virtual bus that is the medium time at the end of the frame, exact to the ns for any
  run shorter than ~100 days (float64 has 53 bits). Use it whenever the interface stamps
  frames on the same clock as ``now_ns``.
- ``rx_stamp="now"``: ``now_ns()`` when the frame is read, for interfaces that stamp
  with another clock (SocketCAN uses CLOCK_REALTIME while the real-time loop runs on
  CLOCK_MONOTONIC), so that all topics of a log share one time axis.

Periodic frames (``send_periodic``, e.g. a kernel-produced SYNC with ``loop.sync:
kernel``): when the wrapped bus has no native periodic sending, python-can's thread
calls this bus's ``send``, so every periodic frame is logged on ``/can/tx``. When it has
one (SocketCAN's broadcast manager: the kernel sends the frames), the individual frames
never pass through Python: the tap logs an INFO event when the task starts and stops,
and logs on ``/can/tx`` the frames the interface echoes back (``Message.is_rx`` false,
only when the bus was opened with ``receive_own_messages=True``) whose id belongs to such
a task, with the kernel's time stamp. Echoes of frames sent through :meth:`send` are not
logged twice. On the receive side a bus never sees its own frames, so without echoes a
kernel-produced SYNC is absent from the log (the cycle times are in ``/psmc/state``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Literal, Protocol

import can
from can.broadcastmanager import CyclicSendTaskABC

from psmc_hil.errors import ParameterError
from psmc_hil.log.schemas import LogLevel


class FrameLog(Protocol):
    """What the tap needs of a logger (``McapLogger`` fits)."""

    def frame(self, direction: Literal["rx", "tx"], msg: can.Message, t_ns: int) -> None: ...

    def event(self, level: int, name: str, text: str, t_ns: int) -> None: ...


#: Source name of the tap's own events.
EVENT_SOURCE = "can.tap"


class TappedBus(can.BusABC):
    """Delegates to ``inner`` and logs every frame sent and received.

    :param inner: the bus to wrap (it is shut down with this one).
    :param log: receives each frame (``frame``) and the tap's events (``event``).
    :param now_ns: the clock of the log, ns (the loop's clock).
    :param rx_stamp: ``"frame"`` or ``"now"``: where received frames' times come from
        (module docstring).
    :raises ParameterError: rx_stamp is neither.
    """

    def __init__(
        self,
        inner: can.BusABC,
        log: FrameLog,
        now_ns: Callable[[], int],
        *,
        rx_stamp: Literal["frame", "now"] = "frame",
    ) -> None:
        if rx_stamp not in ("frame", "now"):
            raise ParameterError(f"rx_stamp must be 'frame' or 'now', got {rx_stamp!r}")
        self._inner = inner
        self._log = log
        self._now_ns = now_ns
        self._rx_now = rx_stamp == "now"
        self._kernel_ids: dict[int, int] = {}  # arbitration id → running kernel tasks
        self._constructed = False
        self.channel_info = f"tapped {inner.channel_info}"
        self._can_protocol = inner.protocol
        super().__init__(channel=getattr(inner, "channel", "") or "")
        self._constructed = True

    @property
    def inner(self) -> can.BusABC:
        """The wrapped bus."""
        return self._inner

    # ------------------------------------------------------------------ frames

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send through the wrapped bus, then log the frame on ``/can/tx``.

        :raises can.CanError: from the wrapped bus (nothing is logged then).
        """
        t_ns = self._now_ns()
        self._inner.send(msg, timeout)
        self._log.frame("tx", msg, t_ns)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """Receive through the wrapped bus and log the frame on ``/can/rx``.

        Filters live on the wrapped bus (:meth:`set_filters`), so this skips ``BusABC.recv``'s
        generic filter-and-retry loop: it is on the per-frame path of every cycle.
        """
        return self._recv_internal(timeout)[0]

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self._inner.recv(timeout)
        if msg is None:
            return None, True
        t_ns = self._now_ns() if self._rx_now else round(msg.timestamp * 1e9)
        if msg.is_rx:
            self._log.frame("rx", msg, t_ns)
        elif msg.arbitration_id in self._kernel_ids:
            self._log.frame("tx", msg, round(msg.timestamp * 1e9))
        return msg, True  # the wrapped bus filtered it already

    # ------------------------------------------------------------------ periodic

    def _send_periodic_internal(
        self,
        msgs: Sequence[can.Message] | can.Message,
        period: float,
        duration: float | None = None,
        autostart: bool = True,
        modifier_callback: Callable[[can.Message], None] | None = None,
    ) -> CyclicSendTaskABC:
        native = type(self._inner)._send_periodic_internal is not can.BusABC._send_periodic_internal
        if not native or modifier_callback is not None:
            # python-can's thread calls self.send: every frame is logged
            return can.BusABC._send_periodic_internal(
                self, msgs, period, duration, autostart, modifier_callback
            )
        task = self._inner.send_periodic(
            msgs, period, duration, store_task=False, autostart=autostart
        )
        batch = [msgs] if isinstance(msgs, can.Message) else list(msgs)
        ids = sorted({m.arbitration_id for m in batch})
        for arbitration_id in ids:
            self._kernel_ids[arbitration_id] = self._kernel_ids.get(arbitration_id, 0) + 1
        names = ", ".join(f"{i:#05x}" for i in ids)
        self._log.event(
            LogLevel.INFO,
            EVENT_SOURCE,
            f"periodic {names} every {period * 1e3:.3f} ms handed to "
            f"{type(self._inner).__name__}; its frames are logged on /can/tx only when "
            "the interface echoes own messages",
            self._now_ns(),
        )
        original_stop = task.stop
        stopped = False

        def stop(*args: Any, **kwargs: Any) -> None:
            nonlocal stopped
            original_stop(*args, **kwargs)
            if not stopped:
                stopped = True
                for arbitration_id in ids:
                    left = self._kernel_ids.get(arbitration_id, 1) - 1
                    if left > 0:
                        self._kernel_ids[arbitration_id] = left
                    else:
                        self._kernel_ids.pop(arbitration_id, None)
                self._log.event(
                    LogLevel.INFO, EVENT_SOURCE, f"periodic {names} stopped", self._now_ns()
                )

        task.stop = stop  # type: ignore[method-assign]
        return task

    # ------------------------------------------------------------------ the rest

    @property
    def filters(self) -> can.typechecking.CanFilters | None:
        """The wrapped bus's filters."""
        return self._inner.filters

    @filters.setter
    def filters(self, filters: can.typechecking.CanFilters | None) -> None:
        self.set_filters(filters)

    def set_filters(self, filters: can.typechecking.CanFilters | None = None) -> None:
        """Set the wrapped bus's filters (BusABC's constructor call is ignored, so that
        wrapping a bus keeps its filters)."""
        if self._constructed:
            self._inner.set_filters(filters)

    @property
    def state(self) -> can.BusState:
        """The wrapped bus's state."""
        return self._inner.state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self._inner.state = new_state

    def fileno(self) -> int:
        """The wrapped bus's file descriptor.

        :raises NotImplementedError: the wrapped bus has none.
        """
        return self._inner.fileno()

    def flush_tx_buffer(self) -> None:
        """Flush the wrapped bus's transmit buffer."""
        self._inner.flush_tx_buffer()

    def shutdown(self) -> None:
        """Stop the periodic tasks, then shut the wrapped bus down. Idempotent."""
        if self._is_shutdown:
            return
        super().shutdown()
        self._inner.shutdown()
