"""What a run says of the real-time virtual rig falling behind real time (pure, no I/O).

The rig's broker notes each time it handled a bus event a millisecond or more late
(``virtual_bus.behind``): the simulated bus and drives stood still, because the machine did not
run the broker's process. A gateway that then waits for feedback sees its drives fall silent
and stops the run, as it must on hardware; the user should learn that the silence was the
simulation's, not the drives' model or the gateway's. Times here are ``time.monotonic_ns()``,
the real-time loop's clock.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from psmc_hil.watchdogs import OVERRUN_STREAK, Trip

#: Event sources: the run's summary, and the line tying a safe stop to the rig.
SUMMARY_SOURCE = "virtual_rig.behind"
TRIP_SOURCE = "virtual_rig.behind_trip"


@dataclass(frozen=True, slots=True)
class RunSpan:
    """The loop's run on the experiment's time axis.

    :param t_start_ns: loop-clock time of the first cycle, ns.
    :param end_ns: loop-clock time the last cycle ended, ns (what the rig did in the safe
        stop after it is not the run's).
    :param t0: experiment time of the first cycle, s.
    :param period_ns: T, ns.
    :param trip_window_cycles: a rig that fell behind within this many cycles before a safe
        stop is tied to it (the feedback watchdog's count and one more).
    """

    t_start_ns: int
    end_ns: int
    t0: float
    period_ns: int
    trip_window_cycles: int

    def t(self, ns: int) -> float:
        """Experiment time of loop-clock time ``ns``, s."""
        return self.t0 + (ns - self.t_start_ns) / 1e9


def _whose_stall(trip: Trip, shared_cpu: bool, who: str) -> str:
    if shared_cpu:
        return f"the simulation was not run ({who})"
    if trip.name == OVERRUN_STREAK:  # the loop itself missed its cycles: the whole machine
        return "the machine stalled the gateway and the simulation together"
    return "the machine stalled the simulation, not the gateway"


def behind_events(
    spans: Sequence[tuple[int, int]], run: RunSpan, trip: Trip | None, shared_cpu: bool = False
) -> list[tuple[str, str]]:
    """``(source, text)`` of the events to log: none when the rig kept up.

    :param spans: ``(start_ns, length_ns)`` of each time the rig fell behind, in order.
    :param run: the loop's time axis.
    :param trip: what stopped the run, if anything.
    :param shared_cpu: the rig shares the loop's CPU: then the gateway's own threads may
        have kept it from running, and the texts do not blame the machine alone.
    """
    who = "the gateway's threads on its CPU or the machine" if shared_cpu else "the machine"
    during = [(s, n) for s, n in spans if s + n > run.t_start_ns and s < run.end_ns]
    if not during:
        return []
    start, longest = max(during, key=lambda span: span[1])
    total = sum(n for _, n in during)
    events = [
        (
            SUMMARY_SOURCE,
            f"the virtual rig fell behind real time {len(during)} time(s) by 1 ms or more "
            f"(longest {longest / 1e6:.1f} ms at t={run.t(start):.3f} s, {total / 1e6:.1f} ms "
            f"in all): the simulated drives stood still then ({who} did not let them run); "
            f"the cycles they missed count against the watchdogs as on hardware",
        )
    ]
    if trip is not None:
        window = run.trip_window_cycles * run.period_ns
        tied = [(s, n) for s, n in during if s <= trip.t_ns and s + n >= trip.t_ns - window]
        if tied:
            s, n = max(tied, key=lambda span: span[1])
            events.append(
                (
                    TRIP_SOURCE,
                    f"the safe stop at t={run.t(trip.t_ns):.3f} s ({trip.name}) came as the "
                    f"virtual rig had fallen {n / 1e6:.1f} ms behind real time (from "
                    f"t={run.t(s):.3f} s): "
                    + _whose_stall(trip, shared_cpu, who),
                )
            )
    return events
