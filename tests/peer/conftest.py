"""python-can's and canopen's own tests against ``virtual_bus`` (see README.md here).

``VIRTUAL_BUS_PEER_MODE`` (``wall`` or ``broker``) chooses the mode; python-can's interface
name ``virtual``, which those tests open, is pointed at :class:`peer_bus.PeerBus` for the tests
of this folder only. Tests that cannot apply to ``virtual_bus`` are skipped by design, each
with its reason (:data:`BY_DESIGN`).
"""

from __future__ import annotations

from collections.abc import Iterator

import can.interfaces
import pytest
from peer_bus import MODE, MODES, stop_brokers

_OURS = ("wall", "broker")
_FD = "CAN FD: virtual_bus carries CAN 2.0 frames only (a dlc above 8 is refused at send)"
_QUEUE = "reads python-can's virtual interface's own receive queue (its VirtualBus.queue)"
_THREAD = ("joins the task's thread (ThreadBasedCyclicSendTask.thread); virtual_bus's in-process "
           "cyclic task is a timer on the medium's clock (the kernel BCM's stand-in), no thread")
_OWN_RACE = ("reads its own echo with bus.recv() while canopen's notifier thread receives on "
             "the same bus: python-can's virtual queues the echo before send() returns, "
             "virtual_bus (like SocketCAN) at the end of the frame, when the notifier may take it")
_PATH = ("compares Message.channel with the channel it opened; a broker bus's channel is the "
         "broker's socket path (the peer suite's channels map to one broker each)")

#: node id suffix → (modes, reason): skipped by design.
BY_DESIGN: dict[str, tuple[tuple[str, ...], str]] = {
    "::Back2BackTestCase::test_fd_message": (_OURS, _FD),
    "::Back2BackTestCase::test_fd_message_with_brs": (_OURS, _FD),
    "::TestThreadSafeBus::test_fd_message": (_OURS, _FD),
    "::TestThreadSafeBus::test_fd_message_with_brs": (_OURS, _FD),
    "SimpleCyclicSendTaskTest::test_cycle_time": (_OURS, _QUEUE),
    "SimpleCyclicSendTaskTest::test_restart_perodic_tasks": (_OURS, _QUEUE),
    "SimpleCyclicSendTaskTest::test_managed_tasks": (("wall",), _THREAD),
    "SimpleCyclicSendTaskTest::test_removing_bus_tasks": (("wall",), _THREAD),
    "SimpleCyclicSendTaskTest::test_stopping_perodic_tasks": (("wall",), _THREAD),
    "TestThreadSafeBus::test_concurrent_writes": (("broker",), _PATH),
    "TestThreadSafeBus::test_filtered_bus": (("broker",), _PATH),
    "NotifierTest::test_multiple_bus": (("broker",), _PATH),
    "TestEmcy::test_emcy_consumer_wait": (
        (*_OURS, "reference"),
        "no bus involved (EmcyConsumer alone); 50 ms thread timing a loaded machine misses"),
    "ListenerTest::testPlayerTypeResolution": (
        (*_OURS, "reference"),
        "log file formats, not the interface; its data files are not part of this copy"),
    "TestScanner::test_scanner_search_limit": (_OURS, _OWN_RACE),
    "TestTime::test_time_producer": (_OURS, _OWN_RACE),
}


def pytest_configure(config: pytest.Config) -> None:
    if MODE not in MODES:
        raise pytest.UsageError(
            f"VIRTUAL_BUS_PEER_MODE must be one of {', '.join(MODES)}, not {MODE!r}")
    # python-can's tests mark a few with pytest-timeout's marker; the plugin is not needed.
    config.addinivalue_line("markers", "timeout(seconds): pytest-timeout's marker (unused)")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        for suffix, (modes, reason) in BY_DESIGN.items():
            if MODE in modes and item.nodeid.endswith(suffix):
                item.add_marker(pytest.mark.skip(reason=f"by design ({MODE}): {reason}"))


@pytest.fixture(autouse=True, scope="module")
def _virtual_is_virtual_bus() -> Iterator[None]:
    """``interface="virtual"`` opens a :class:`peer_bus.PeerBus` while these tests run."""
    backends = can.interfaces.BACKENDS
    if MODE == "reference":
        yield
        return
    saved = backends["virtual"]
    backends["virtual"] = ("peer_bus", "PeerBus")
    try:
        yield
    finally:
        backends["virtual"] = saved


@pytest.fixture(autouse=True, scope="session")
def _brokers() -> Iterator[None]:
    yield
    stop_brokers()
