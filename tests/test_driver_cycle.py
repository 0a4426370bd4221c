"""The driver's cyclic API as the loop uses it: read (one snapshot), write (what it did),
error frames windowed and bus-off recognised in the driver (drivers.cia402.group)."""

from __future__ import annotations

import can
from test_driver_bringup import LIMIT, MS, PERIOD_NS, SimRig, make_rig

from drivers.cia402.drive import HealthStatus
from virtual_bus.drive_faults import PowerCut, PowerCutMode


def cycle(rig: SimRig, tau: tuple[float, float]) -> tuple[object, object]:
    """One gateway cycle through read and write; (snapshot fields, command result)."""
    group = rig.group
    t = rig.medium.now_ns()
    group.begin_cycle()
    rig.bus.send(group.sync_message)
    rig.medium.advance_to(t + 700_000)
    while (msg := rig.bus.recv(0)) is not None:
        assert group.on_frame(msg, round(msg.timestamp * 1e9)) is None
    snapshot = group.read(t)
    seen = (snapshot.q, list(snapshot.fresh), snapshot.complete, snapshot.voltage,
            list(snapshot.statusword), snapshot.health.status)
    command = group.write_torques(tau, t)
    result = (command.clamped, list(command.torque_cmd_raw))
    rig.medium.advance_to(t + PERIOD_NS)
    return seen, result


def test_read_returns_this_cycle_s_feedback_and_health_in_one_object() -> None:
    rig = make_rig()
    try:
        rig.group.bring_up()
        rig.plant.q = [0.25, -0.5]
        for _ in range(3):
            seen, _ = cycle(rig, (0.0, 0.0))
        q, fresh, complete, voltage, statuswords, status = seen  # type: ignore[misc]
        assert q == tuple(rig.group.q)
        assert abs(q[0] - 0.25) < 1e-4 and abs(q[1] + 0.5) < 1e-4
        assert (fresh, complete, voltage, status) == ([True, True], True, True, HealthStatus.OK)
        assert statuswords == list(rig.group.statusword)
        assert rig.group.read(rig.medium.now_ns()) is rig.group.read(rig.medium.now_ns())
    finally:
        rig.close()


def test_read_reports_a_lost_voltage_from_the_statusword() -> None:
    rig = make_rig(faults=[PowerCut(0.005, 1000.0, PowerCutMode.VOLTAGE, joint=1)])
    try:
        rig.group.bring_up()
        rig.start_scenario()
        before, _ = cycle(rig, (0.0, 0.0))
        assert before[3] is True  # type: ignore[index]
        for _ in range(10):
            seen, _ = cycle(rig, (0.0, 0.0))
        assert seen[3] is False  # type: ignore[index]
        assert not seen[4][1] & 0x10  # type: ignore[index]
    finally:
        rig.close()


def test_write_says_whether_the_clamp_fired_this_cycle() -> None:
    rig = make_rig()
    try:
        rig.group.bring_up()
        cycle(rig, (0.0, 0.0))
        _, (clamped, raw) = cycle(rig, (LIMIT + 1.0, 0.0))  # type: ignore[misc]
        assert clamped is True
        assert raw == list(rig.group.torque_cmd_raw)
        _, (clamped, _) = cycle(rig, (LIMIT - 1.0, 0.0))  # type: ignore[misc]
        assert clamped is False
        # the command reached the drive: each cycle's frame carries that cycle's torque
        cycle(rig, (5.0, -3.0))
        _, (_, raw) = cycle(rig, (5.0, -3.0))  # type: ignore[misc]
        assert raw == [78, 47]
        assert abs(rig.plant.tau[0] - 5.0) < 0.033 and abs(rig.plant.tau[1] + 3.0) < 0.033
    finally:
        rig.close()


def test_more_than_50_error_frames_within_a_second_stop() -> None:
    rig = make_rig()
    try:
        rig.group.bring_up()
        error = can.Message(is_error_frame=True, arbitration_id=0x004)  # controller problems
        for i in range(50):
            assert rig.group.on_frame(error, i * MS) is None
        health = rig.group.on_frame(error, 50 * MS)
        assert health is not None
        assert (health.status, health.reason) == (HealthStatus.STOP, "bus_error")
        assert health.detail == "51 error frames within 1 s"
        assert rig.group.counters["error_frames"] == 51
    finally:
        rig.close()


def test_error_frames_spread_over_more_than_a_second_do_not_stop() -> None:
    rig = make_rig()
    try:
        rig.group.bring_up()
        error = can.Message(is_error_frame=True, arbitration_id=0x004)
        for i in range(200):
            assert rig.group.on_frame(error, i * 25 * MS) is None  # 41 within any second
    finally:
        rig.close()


def test_a_bus_off_error_frame_stops_at_once() -> None:
    rig = make_rig()
    try:
        rig.group.bring_up()
        health = rig.group.on_frame(can.Message(is_error_frame=True, arbitration_id=0x40), 0)
        assert health is not None
        assert (health.status, health.reason) == (HealthStatus.STOP, "bus_off")
        assert health.detail == "the CAN controller reports bus-off"
    finally:
        rig.close()
