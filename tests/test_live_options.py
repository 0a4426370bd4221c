"""``--live`` and ``--pace``: their forms, the one-line errors (exit 2, before anything moves),
and the paced lockstep clock (simulated time at FACTOR × wall time, never caught up in a burst).
"""

from __future__ import annotations

import math
import re
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from psmc_hil.cli import main
from psmc_hil.live.address import LiveAddress, LiveOptionError, check_pace, parse_live, reserve
from psmc_hil.live.pacing import PacedClock

ROOT = Path(__file__).resolve().parent.parent
VIRTUAL = ROOT / "configs" / "virtual.yaml"


@pytest.mark.parametrize(
    ("text", "address"),
    [
        ("8765", LiveAddress("127.0.0.1", 8765)),
        ("0", LiveAddress("127.0.0.1", 0)),
        ("localhost:9000", LiveAddress("localhost", 9000)),
        ("[::1]:8765", LiveAddress("::1", 8765)),
    ],
)
def test_live_forms(text: str, address: LiveAddress) -> None:
    assert parse_live(text) == address


@pytest.mark.parametrize("text", ["", "x", "70000", ":8765", "::1:8765", "host:-1", "1.5"])
def test_bad_live_forms(text: str) -> None:
    with pytest.raises(LiveOptionError, match="--live"):
        parse_live(text)


@pytest.mark.parametrize("pace", [0.0, -1.0, math.inf, math.nan])
def test_bad_paces(pace: float) -> None:
    with pytest.raises(LiveOptionError, match="--pace"):
        check_pace(pace)


@pytest.fixture
def busy_port() -> Iterator[int]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        yield s.getsockname()[1]


def test_port_zero_becomes_a_free_port_and_a_busy_one_is_refused(busy_port: int) -> None:
    assert reserve(LiveAddress("127.0.0.1", 0)).port > 0
    assert reserve(LiveAddress("localhost", 0)).host == "127.0.0.1"
    with pytest.raises(LiveOptionError, match="cannot listen there"):
        reserve(LiveAddress("127.0.0.1", busy_port))


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--live", "127.0.0.1:{busy}"], "cannot listen there"),
        (["--live", "nohost.invalid:0"], "cannot resolve the host"),
        (["--live", "abc"], "expected [HOST:]PORT"),
        (["--pace", "0"], "must be a finite number > 0"),
        (["--pace", "nan"], "must be a finite number > 0"),
        (["--pace", "2", "--realtime"], "paces a lockstep run"),
    ],
)
def test_bad_values_are_one_line_and_exit_2(
    args: list[str], says: str, busy_port: int, tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "x.mcap"
    argv = ["run", "--config", str(VIRTUAL), "--virtual", "--out", str(out), "-q"]
    assert main([*argv, *(a.format(busy=busy_port) for a in args)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and says in err, err
    assert not out.exists()  # nothing moved


class _Medium:
    def __init__(self) -> None:
        self.t = 0

    def now_ns(self) -> int:
        return self.t

    def advance_to(self, t_ns: int) -> None:
        self.t = t_ns


class _Wall:
    """A wall clock that the simulation costs ``cost_ns`` per sleep_until, plus the sleeps."""

    def __init__(self, cost_ns: int) -> None:
        self.t = 0
        self.cost_ns = cost_ns
        self.slept: list[float] = []

    def now(self) -> int:
        self.t += self.cost_ns
        return self.t

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.t += round(s * 1e9)


def _paced(factor: float, cost_ns: int) -> tuple[PacedClock, _Medium, _Wall]:
    from psmc_hil.clock import SimulatedClock

    medium, wall = _Medium(), _Wall(cost_ns)
    return PacedClock(SimulatedClock(medium), factor, wall.now, wall.sleep), medium, wall


def test_paced_simulated_time_runs_at_factor_times_wall_time() -> None:
    clock, medium, wall = _paced(2.0, cost_ns=100_000)
    assert clock.kind == "simulated"
    for k in range(1, 1001):
        assert clock.sleep_until(k * 1_000_000) == k * 1_000_000 == medium.t
    # 1 s of simulated time after the first wake-up took 0.5 s of wall time
    assert wall.t == pytest.approx(100_000 + 999 * 500_000 + 100_000, abs=200_000)


def test_a_slow_simulation_is_not_caught_up_in_a_burst() -> None:
    clock, _medium, wall = _paced(1.0, cost_ns=0)
    clock.sleep_until(1_000_000)
    wall.t += 2_000_000_000  # the simulation stalls for 2 s of wall time
    clock.sleep_until(2_000_000)
    wall.slept.clear()
    for k in range(3, 13):
        clock.sleep_until(k * 1_000_000)
    assert sum(wall.slept) == pytest.approx(0.010, abs=1e-6)  # paced again, 1 ms per ms


def test_the_python_api_takes_live_and_pace(tmp_path: Path) -> None:
    import psmc_hil

    with pytest.raises(LiveOptionError, match="--pace"):
        psmc_hil.run(VIRTUAL, pace=-2.0, out=tmp_path / "x.mcap")
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize("quiet", ["-q", "-qq"])
def test_the_live_address_is_shown_even_when_quiet(
    quiet: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The address is what ``--live 0`` asked for (the port is known by this line alone), so
    ``-q`` hides the other lines but not this one."""
    pytest.importorskip("foxglove")
    out = tmp_path / "q.mcap"
    argv = ["run", "--config", str(VIRTUAL), "--virtual", "--out", str(out), "--duration",
            "0.05", "--live", "0", quiet]
    assert main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 1 and re.fullmatch(r"psmc-hil: live view: ws://127\.0\.0\.1:\d+ .*",
                                            lines[0]), lines
