"""The safe stop lands on every drive whose bus works (issue 11's measured failures).

Each case runs the gateway on the lockstep virtual rig and checks, from the log's ``/can/tx``
frames and from the simulated drives, that the last controlword every reachable drive got
disables it, and that ``/events`` and stderr say per node what was confirmed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from test_gateway import (
    Captured,
    assert_mcap_complete,
    captured,
    run,
    scenario_event,
    write_config,
)

import drivers.cia402.group as group_module
import psmc_hil.gateway as gateway
from cia402.objects import State
from drivers.cia402.group import DriveGroup
from psmc_hil.cli import main
from psmc_hil.replay.reader import read_log
from psmc_hil.stop_check import last_controlwords

__all__ = ["captured"]  # the fixture, imported for this module's tests

NODES = (1, 2)


def stop_events(path: Path) -> list[str]:
    return [text for _, _, name, text in read_log(path).events if name == "cia402.safe_stop"]


def test_silent_drive_does_not_hold_up_the_other_and_gets_a_disabling_rpdo(
    tmp_path: Path, captured: Captured, capsys: pytest.CaptureFixture[str]
) -> None:
    """Measured: node 2 silent at the stop → the old sequence skipped 0x07/0x00 and went to
    NMT; the last controlword was 0x0007. Now node 1 is confirmed disabled by SDO, node 2 is
    reported silent, and both got RPDO quick stop with zero torque."""
    body = scenario_event("{kind: silent, start: 0.1, end: 100.0, joint: 1}")
    code, out = run(tmp_path, body, duration=1.0)
    assert code == 3
    log = read_log(out)
    last = last_controlwords(log.frames_tx, NODES)
    assert all(cw.disabling for cw in last.values()), last
    events = stop_events(out)
    assert any(t.startswith("node 1: disabled, confirmed by SDO 0x6041 = ") for t in events)
    assert any(t.startswith("node 2: silent (no SDO reply") for t in events), events
    assert captured.rig.drives[0].state is State.SWITCH_ON_DISABLED
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-2].startswith("psmc-hil: safe stop: node 1: disabled, confirmed by SDO")
    assert err[-1].startswith("psmc-hil: safe stop: node 2: silent")
    assert "last controlword 0x0002 sent by RPDO" in err[-1]


def test_bus_off_during_the_run_is_waited_out_and_the_stop_resent(
    tmp_path: Path, captured: Captured
) -> None:
    """Measured: after a bus-off nothing of the stop got out and it was never retried; the
    drives' last RPDO was 0x000F with torque. Now the stop waits for the bus (bounded by
    drives.safe_stop_timeout) and both drives end disabled, confirmed. The drives' own SYNC
    and RPDO watchdogs are off: only the gateway's stop can disable them."""
    body = (
        "rig:\n  drives:\n"
        "    - {sync_timeout: 0, command_timeout: 0}\n"
        "    - {sync_timeout: 0, command_timeout: 0}\n"
        "  bus_faults:\n    - {kind: bus_off, start: 1.0, end: 1.15}\n"
    )
    code, out = run(tmp_path, body)
    assert code == 3
    log = read_log(out)
    last = last_controlwords(log.frames_tx, NODES)
    assert all(cw.disabling for cw in last.values()), last
    events = stop_events(out)
    for node in NODES:
        assert any(t.startswith(f"node {node}: disabled, confirmed") for t in events), events
    for drive in captured.rig.drives:
        assert drive.state is State.SWITCH_ON_DISABLED, drive.node_id


def test_lost_sdo_replies_are_retried(tmp_path: Path, captured: Captured) -> None:
    """Measured: one lost 0x58x reply made the gateway abandon the sequence and the drive
    stayed 'switched on'. Now each request is retried: both drives end confirmed disabled,
    and some request to node 1 was sent more than once."""
    body = (
        scenario_event("{kind: encoder_glitch, start: 0.1, increments: 5000000, joint: 0}")
        + "rig:\n  bus_faults:\n"
        "    - {kind: drop, ids: [0x581], probability: 0.5, start: 0.2, end: 100.0}\n"
    )
    code, out = run(tmp_path, body)
    assert code == 3
    log = read_log(out)
    events = stop_events(out)
    for node in NODES:
        assert any(t.startswith(f"node {node}: disabled, confirmed") for t in events), events
    for drive in captured.rig.drives:
        assert drive.state is State.SWITCH_ON_DISABLED, drive.node_id
    tx = log.frames_tx
    stop_start = int(tx["t_ns"][tx["id"] == 0x201][-1])  # the last RPDO round
    requests = [bytes(f["data"]) for f in tx if f["id"] == 0x601 and f["t_ns"] > stop_start]
    assert len(requests) > len(set(requests)), "no request was retried"


def test_two_runs_timing_out_sdo_log_identical_frames(tmp_path: Path) -> None:
    """Lockstep through the stop's timeouts: SDO waits for a silent node run on the simulated
    clock, so two runs with babble on the bus give the same /can/rx and /can/tx data."""
    body = scenario_event("{kind: silent, start: 0.1, end: 100.0, joint: 1}") + (
        "rig:\n  bus_faults:\n"
        "    - {kind: babble, id: 0x7F0, rate: 2000.0, start: 0.5, end: 100.0}\n"
    )
    frames = []
    for name in ("a", "b"):
        config = write_config(tmp_path, body, f"{name}.yaml")
        out = tmp_path / f"{name}.mcap"
        assert main(["run", "--config", str(config), "--virtual", "--duration", "1.0",
                     "--out", str(out)]) == 3
        with out.open("rb") as f:
            frames.append(
                [
                    (ch.topic, m.data)
                    for _, ch, m in make_reader(f).iter_messages()
                    if ch.topic in ("/can/rx", "/can/tx")
                ]
            )
    assert len(frames[0]) > 1000
    assert frames[0] == frames[1]


def test_a_short_bus_off_during_bring_up_is_waited_out(tmp_path: Path) -> None:
    """Measured: a 0.6 ms bus-off during bring-up failed it with no retry (exit 3). A send the
    bus refuses is now retried each period on the loop's clock, bounded by
    drives.safe_stop_timeout, and bring-up goes on."""
    body = "rig:\n  bus_faults:\n    - {kind: bus_off, start: 0.005, end: 0.0056}\n"
    code, out = run(tmp_path, body, duration=0.3)
    assert code == 0
    warnings = [t for _, level, _, t in read_log(out).events if level == 30]
    assert any("CAN send failed" in t and "retrying for up to 2 s" in t for t in warnings)


def test_a_stop_that_raises_still_stops_the_heartbeat_closes_the_log_and_exits_3(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Measured: an exception in the stop (an IndexError after an SDO abort) escaped the
    gateway's finally: the host heartbeat kept beating, the MCAP had no summary, the bus and
    the rig were not closed and the exit code was neither 0 nor 3. Now each teardown step
    runs on its own and the run exits 3 with one line."""
    groups: list[DriveGroup] = []
    closed: list[str] = []
    shutdown = DriveGroup.shutdown

    def record(self: DriveGroup) -> None:
        groups.append(self)
        shutdown(self)

    def broken(*_args: object) -> None:
        raise IndexError("tuple index out of range")

    build = gateway._lockstep_rig

    def tracked(config: Any, start: tuple[float, float]) -> Any:
        made = build(config, start)
        close = made.close

        def closing() -> None:
            closed.append("rig")
            close()

        made.close = closing
        return made

    monkeypatch.setattr(DriveGroup, "shutdown", record)
    monkeypatch.setattr(group_module, "run_safe_stop", broken)
    monkeypatch.setattr(gateway, "_lockstep_rig", tracked)
    code, out = run(tmp_path, "", duration=0.3)
    assert code == 3
    assert_mcap_complete(out)
    assert groups and not groups[0].host_heartbeat.running
    assert closed == ["rig"]
    err = capsys.readouterr().err
    assert "psmc-hil: safe stop: safe stop failed: IndexError: tuple index out of range" in err
    assert "Traceback" not in err


def test_every_step_to_a_silent_node_fits_in_the_stop_bound(tmp_path: Path) -> None:
    """Measured: with the bring-up SDO timeout (0.5 s × 3 attempts) the first step alone took
    1.5 s of the 2 s bound and a silent node never got the SDO disable. With the stop's own
    reply timeout (drives.safe_stop_sdo_timeout, 0.05 s) all three steps are sent 3 times
    each and the node ends on its statusword read, well before the bound."""
    body = scenario_event("{kind: silent, start: 0.1, end: 100.0, joint: 1}")
    code, out = run(tmp_path, body, duration=1.0)
    assert code == 3
    events = stop_events(out)
    assert any(t.startswith("node 2: silent (no SDO reply to statusword after 3 attempts)")
               for t in events), events
    tx = read_log(out).frames_tx
    stop_start = int(tx["t_ns"][tx["id"] == 0x202][-1])  # the last RPDO round
    requests = [bytes(f["data"][:4]) for f in tx if f["id"] == 0x602 and f["t_ns"] > stop_start]
    assert requests.count(b"\x2b\x40\x60\x00") == 3  # controlword 0x0000, 3 attempts


def test_a_drive_not_confirmed_disabled_at_the_end_of_a_run_exits_3(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Measured: a node going silent just before the end of the run was reported
    'shutdown: node 2: silent ...' and the run exited 0. Now it exits 3 with one line."""
    body = scenario_event("{kind: silent, start: 0.299, end: 100.0, joint: 1}")
    code, out = run(tmp_path, body, duration=0.5)
    events = stop_events(out)
    assert any(t.startswith("node 2: silent") for t in events), events
    assert not any(name.startswith("watchdog.") for _, _, name, _ in read_log(out).events)
    assert code == 3
    err = capsys.readouterr().err
    assert "psmc-hil: safe stop: node(s) 2 not confirmed disabled at the end of the run" in err
