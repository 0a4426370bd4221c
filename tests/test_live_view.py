"""``--live``: a Foxglove WebSocket protocol client connects to a running lockstep run,
subscribes, and decodes ``/psmc/state`` from the schema the server advertised (mcap_ros2's
CDR decoder, independent of the project's); a stalled client and one that drops its
connection leave the run's log as it is without ``--live``."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

from live_client import LiveClient
from mcap.reader import make_reader
from mcap_ros2._dynamic import generate_dynamic

ROOT = Path(__file__).resolve().parent.parent
VIRTUAL = ROOT / "configs" / "virtual.yaml"
CLI = [sys.executable, "-c", "import sys; from psmc_hil.cli import main; sys.exit(main())"]
sys.path.insert(0, str(ROOT / "tools"))
from log_digest import digest_log  # noqa: E402

PINNED = json.loads((ROOT / "tests/data/lockstep_digests.json").read_text())
TOPICS = ["/can/rx", "/can/tx", "/psmc/state", "/events"]


def _start(tmp: Path, out: Path, *extra: str) -> tuple[subprocess.Popen[str], str]:
    """A lockstep run with ``--live 0``; returns it and the address it printed."""
    proc = subprocess.Popen(
        [*CLI, "run", "--config", str(VIRTUAL), "--virtual", "--out", str(out),
         "--live", "0", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "TMPDIR": str(tmp)},
    )
    assert proc.stdout is not None
    for line in proc.stdout:
        found = re.search(r"live view: (ws://127\.0\.0\.1:[0-9]+) ", line)
        if found:
            return proc, found.group(1)
    raise AssertionError(f"no live view address: {proc.communicate()}")


def _finish(proc: subprocess.Popen[str]) -> str:
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stdout + stderr
    assert "Traceback" not in stderr
    return stdout


def _log_channels(path: Path) -> dict[str, tuple[str, str, str, str]]:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return {
        c.topic: (
            c.message_encoding,
            summary.schemas[c.schema_id].name,
            summary.schemas[c.schema_id].encoding,
            summary.schemas[c.schema_id].data.decode(),
        )
        for c in summary.channels.values()
    }


def _state_messages(path: Path) -> dict[bytes, int]:
    with path.open("rb") as f:
        return {
            m.data: m.log_time
            for _s, _c, m in make_reader(f).iter_messages(topics=["/psmc/state"])
        }


def test_a_client_decodes_cycle_states_from_the_advertised_schema(tmp_path: Path) -> None:
    out = tmp_path / "live.mcap"
    proc, url = _start(tmp_path, out, "--duration", "2")
    try:
        with LiveClient(url) as client:
            client.read_advertisements(len(TOPICS))
            assert client.ws.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
            assert client.info["name"] == "psmc-hil"
            subs = client.subscribe(["/psmc/state"])
            received = client.messages(200)
        _finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    advertised = {
        topic: (c["encoding"], c["schemaName"], c["schemaEncoding"], c["schema"])
        for topic, c in client.channels.items()
    }
    assert advertised == _log_channels(out)  # the same topics, schemas and encodings
    assert advertised["/psmc/state"][:3] == ("cdr", "psmc_hil/msg/CycleState", "ros2msg")
    _, name, _, text = advertised["/psmc/state"]
    decode = generate_dynamic(name, text)[name]
    states = [decode(m.data) for m in received]
    assert {m.subscription for m in received} == set(subs) == {1}
    cycles = [s.cycle for s in states]
    assert cycles == list(range(cycles[0], cycles[0] + len(cycles)))  # none lost, in order
    assert all(len(s.q) == 2 and len(s.tau) == 2 and len(s.p) == 2 for s in states)
    assert abs((states[-1].t - states[0].t) - 0.001 * (len(states) - 1)) < 1e-9
    logged = _state_messages(out)  # each as in the file: data and log time
    assert all(logged[m.data] == m.log_time_ns for m in received)


def test_a_stalled_and_a_disconnecting_client_leave_the_log_as_it_is(tmp_path: Path) -> None:
    """The whole run of configs/virtual.yaml as fast as it goes, one client subscribed to
    everything that never reads (a 2 KiB receive buffer: the server's sends back up at once),
    another that drops its TCP connection mid-stream: the run ends as usual and its message
    data are the pinned ones of tests/test_lockstep_digests.py."""
    out = tmp_path / "live.mcap"
    proc, url = _start(tmp_path, out, "--pace", "1000")
    try:
        with LiveClient(url, receive_buffer=2048) as stalled, LiveClient(url) as dropping:
            stalled.read_advertisements(len(TOPICS))
            stalled.subscribe(TOPICS)  # and then never reads
            dropping.read_advertisements(len(TOPICS))
            dropping.subscribe(TOPICS)
            assert len(dropping.messages(500)) == 500
            dropping.ws.socket.close()  # no close handshake
            _finish(proc)
            late = stalled.drain()
    finally:
        if proc.poll() is None:
            proc.kill()
    digest = digest_log(out)
    assert digest == PINNED["configs/virtual.yaml"]
    total = sum(int(d["messages"]) for d in digest.values())  # type: ignore[call-overload]
    assert late < total  # the stalled client really was: the server dropped what it could not send
