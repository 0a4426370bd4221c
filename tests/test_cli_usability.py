"""The first hour of a user (issue 16 b): the quick start with every run option, where logs go,
``--out`` that never clobbers, ``python -m psmc_hil``, ``--help`` with examples and exit codes,
``-q``/``-v``, and one set of numbers in the run's own output."""

from __future__ import annotations

import argparse
import logging
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from psmc_hil import cli, gateway
from psmc_hil.cli_logging import EVENTS, LOGGER_NAME, console_logging
from psmc_hil.config_model import Config
from psmc_hil.options import RunOptions
from psmc_hil.replay.analysis import bus_load, summarize
from psmc_hil.replay.logdata import FRAME_DTYPE
from psmc_hil.replay.reader import read_log
from psmc_hil.watchdogs import Trip

REPO = Path(__file__).resolve().parent.parent
VIRTUAL = REPO / "configs" / "virtual.yaml"
SHORT = ["--duration", "0.3"]


def one_line(text: str) -> str:
    lines = text.splitlines()
    assert len(lines) == 1, text
    assert "Traceback" not in text
    return lines[0]


@pytest.fixture
def recorded(monkeypatch: pytest.MonkeyPatch) -> list[tuple[Config, RunOptions]]:
    """run_gateway replaced by a recorder (returns 0)."""
    calls: list[tuple[Config, RunOptions]] = []

    def run_gateway(config: Config, options: RunOptions, stop: object = None) -> int:
        calls.append((config, options))
        return 0

    monkeypatch.setattr(gateway, "run_gateway", run_gateway)
    return calls


# --------------------------------------------------------------------------- run options


def test_quick_start_takes_every_run_option(
    recorded: list[tuple[Config, RunOptions]], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # no ./configs here: the shipped virtual.yaml
    out = tmp_path / "x.mcap"
    argv = ["--virtual", "--duration", "2", "--out", str(out), "--seed", "5", "--realtime"]
    assert cli.main([*argv, "--force"]) == 0
    ((config, options),) = recorded
    assert config.source_path == VIRTUAL
    assert config.scenario.duration == 2.0 and config.scenario.seed == 5
    assert options == RunOptions(
        virtual=True, realtime=True, duration=2.0, out=out, seed=5, progress=False, force=True
    )


def test_quick_start_config_picks_another_file(
    recorded: list[tuple[Config, RunOptions]], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(REPO)
    assert cli.main(["--virtual", "--config", "configs/paper/A.yaml"]) == 0
    ((config, _),) = recorded
    assert config.source_path == Path("configs/paper/A.yaml")
    assert config.controller.limits.force_norm == 40.0 and config.controller.L == 0.0


def test_a_configs_path_not_here_names_the_shipped_file(
    recorded: list[tuple[Config, RunOptions]],
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.chdir(tmp_path)
    assert cli.main(["--virtual", "--config", "configs/paper/B.yaml"]) == 0
    ((config, _),) = recorded
    shipped = REPO / "configs" / "paper" / "B.yaml"
    assert config.source_path == shipped and config.controller.H == 0.2
    assert one_line(capsys.readouterr().out) == (
        f"psmc-hil: configs/paper/B.yaml: none in the current directory; the shipped {shipped}"
    )
    assert cli.main(["check-config", "configs/nowhere.yaml"]) == 2


def test_run_and_quick_start_share_one_definition_of_the_run_options() -> None:
    def options(parser: argparse.ArgumentParser) -> set[str]:
        return {s for a in parser._actions for s in a.option_strings}

    reference = argparse.ArgumentParser(add_help=False)
    cli.add_run_arguments(reference, config_required=False)
    wanted = options(reference)
    assert {"--config", "--out", "--duration", "--seed", "--realtime", "--force"} <= wanted
    parser = cli.build_parser()
    run = next(
        a for a in parser._actions if isinstance(a, argparse._SubParsersAction)
    ).choices["run"]
    assert wanted <= options(parser) and wanted <= options(run)


@pytest.mark.parametrize(
    "argv",
    [["--duration", "2"], ["--out", "x.mcap", "check-config", str(VIRTUAL)]],
    ids=["no-command", "check-config"],
)
def test_run_options_elsewhere_are_a_usage_error(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "is an option of run and of --virtual" in err and "Traceback" not in err


# --------------------------------------------------------------------------- the log file


@pytest.mark.parametrize(
    ("out", "force", "expected"),
    [
        ("x.csv", False, "--out x.csv: a log file must end in .mcap"),
        ("existing.mcap", False, "--out existing.mcap: exists; use --force to write over it"),
        ("run.mcap", True, "--out run.mcap: is an input of this command"),
        ("drive.mcap", True, "--out drive.mcap: is an input of this command"),
        ("folder.mcap", True, "--out folder.mcap: is a directory"),
    ],
    ids=["suffix", "exists", "config", "eds", "directory"],
)
def test_out_never_clobbers(
    out: str,
    force: bool,
    expected: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.chdir(tmp_path)
    eds = (REPO / "configs" / "drives" / "psmc-sim-drive.eds").read_bytes()
    (tmp_path / "drive.mcap").write_bytes(eds)  # an EDS by any other name
    config = tmp_path / "run.mcap"  # a configuration named like a log
    config.write_text(f"base: {VIRTUAL}\ndrives:\n  eds: drive.mcap\n", encoding="utf-8")
    (tmp_path / "existing.mcap").write_bytes(b"precious")
    (tmp_path / "folder.mcap").mkdir()
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    argv = ["run", "--config", "run.mcap", "--out", out, *SHORT] + (["--force"] if force else [])
    assert cli.main(argv) == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith(f"psmc-hil: error: {expected}"), line
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before
    assert not (tmp_path / "runs").exists()


def test_log_path_template_obeys_the_same_rules(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "c.yaml").write_text(
        f"base: {VIRTUAL}\nlog:\n  path: logs/{{name}}.csv\n", encoding="utf-8"
    )
    assert cli.main(["run", "--config", "c.yaml", *SHORT]) == 2
    line = one_line(capsys.readouterr().err)
    assert line == f"psmc-hil: error: log.path {tmp_path}/logs/c.csv: a log file must end in .mcap"


def test_logs_go_to_runs_of_the_current_directory_and_force_writes_over(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    assert cli.main(["--virtual", *SHORT]) == 0
    (log,) = (tmp_path / "runs").iterdir()
    assert re.fullmatch(r"virtual-\d{8}T\d{6}Z\.mcap", log.name), log.name
    capsys.readouterr()
    assert cli.main(["--virtual", *SHORT, "--out", str(log)]) == 2
    assert one_line(capsys.readouterr().err).endswith("exists; use --force to write over it")
    log.write_bytes(b"old")
    assert cli.main(["--virtual", *SHORT, "--out", str(log), "--force", "--seed", "1"]) == 0
    assert read_log(log).metadata["psmc_hil.run"]["seed"] == "1"


# --------------------------------------------------------------------------- the run's output


def test_run_summary_says_what_replay_says(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r.mcap"
    assert cli.main(["--virtual", "--duration", "0.5", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "nan" not in printed.lower()
    summary = summarize(read_log(out))
    t = summary.timing
    assert f"wake-up lateness: p99 {t.lateness_p99_us:.1f} µs, max {t.lateness_max_us:.1f} µs" in (
        printed
    )
    assert (
        f"compute: p50 {t.compute_p50_us:.1f} µs, p99 {t.compute_p99_us:.1f} µs, "
        f"max {t.compute_max_us:.1f} µs"
    ) in printed
    assert f"cycles: {summary.cycles}   deadline misses: {summary.deadline_missed}" in printed
    # joints by their configured names, nowhere by index
    assert re.search(r"^  left: max \|τ\| ", printed, re.M), printed
    assert re.search(r"^  right: max \|τ\| ", printed, re.M), printed
    assert "joint 0" not in printed and "joint 1" not in printed
    match = re.search(
        r"bus load \(logged frames, worst-case bit times\): mean ([\d.]+) %, "
        r"peak \(windows of ≥ 1 s\) ([\d.]+) %",
        printed,
    )
    assert match is not None, printed
    assert float(match.group(2)) >= float(match.group(1))


def test_trip_line_is_in_experiment_time() -> None:
    start = 5_000_000_000
    trip = Trip("feedback_missing", start + 700_000_000, "joint left: no feedback for 3 cycles")
    assert trip.line(start, -0.2) == (
        "safe stop: watchdog feedback_missing at t=0.500 s: joint left: no feedback for 3 cycles"
    )


def test_safe_stop_lines_use_one_clock(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A trip at experiment time ~0.1 s: stderr, the FATAL event and the drivers' 'safe stop
    requested' event all name the same experiment time."""
    config = tmp_path / "silent.yaml"
    config.write_text(
        f"base: {VIRTUAL}\nscenario:\n  t0: -0.2\n  events:\n"
        "    - {kind: silent, start: 0.1, end: 0.5, joint: 1}\n",
        encoding="utf-8",
    )
    out = tmp_path / "s.mcap"
    assert cli.main(["run", "--config", str(config), "--duration", "1", "--out", str(out)]) == 3
    printed = capsys.readouterr()
    err = printed.err
    # the event outlived the log: its figures are n/a with the reason, never nan
    assert "nan" not in printed.out.lower()
    assert re.search(r"^  silent 0.10 … 0.50 s: error at end n/a \(the log ends at 0\.1\d\d s\)",
                     printed.out, re.M), printed.out
    said = re.search(r"safe stop: watchdog feedback_missing at t=(-?[\d.]+) s", err)
    assert said is not None, err
    t_trip = float(said.group(1))
    assert 0.1 < t_trip < 0.2, err
    texts = [text for _, _, _, text in read_log(out).events]
    requested = [m for t in texts if (m := re.search(r"safe stop requested at (-?[\d.]+) s", t))]
    assert requested, texts
    assert float(requested[0].group(1)) == pytest.approx(t_trip, abs=1e-3), texts


def test_progress_line_is_in_experiment_time(capsys: pytest.CaptureFixture[str]) -> None:
    progress = gateway._Progress(-1.0, 9.0)
    progress(0.0)
    progress(1.0)
    out = capsys.readouterr().out
    assert out == "\r  t =  -1.0 s of -1.0 … 8.0 s\r  t =   8.0 s of -1.0 … 8.0 s"


# --------------------------------------------------------------------------- help, -m, -q/-v


@pytest.mark.parametrize("command", [[], ["run"], ["check-config"], ["replay"]])
def test_help_has_examples_and_exit_codes(
    command: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main([*command, "--help"]) == 0
    text = capsys.readouterr().out
    assert "examples:" in text and "exit codes:" in text, text
    assert re.search(r"^  2 ", text, re.M), text


def test_python_dash_m_is_the_command(tmp_path: Path) -> None:
    run = subprocess.run(
        [sys.executable, "-m", "psmc_hil", "check-config", str(VIRTUAL)],
        cwd=tmp_path, capture_output=True, text=True, timeout=120, check=False,
    )
    assert run.returncode == 0, run.stderr
    assert one_line(run.stdout).startswith(f"ok: {VIRTUAL} (2 joints")
    bad = subprocess.run(
        [sys.executable, "-m", "psmc_hil", "fly"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120, check=False,
    )
    assert bad.returncode == 2 and "usage: psmc-hil" in bad.stderr


@pytest.mark.parametrize(
    ("flags", "level"),
    [([], logging.INFO), (["-q"], logging.WARNING), (["-qq"], logging.ERROR),
     (["-v"], logging.DEBUG), (["-v", "-q"], logging.INFO)],
)
def test_quiet_and_verbose_set_the_psmc_hil_logger(
    flags: list[str], level: int, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    seen: list[int] = []
    monkeypatch.setattr(
        cli, "_check_config", lambda path: seen.append(logging.getLogger(LOGGER_NAME).level) or 0
    )
    assert cli.main([*flags, "check-config", str(VIRTUAL)]) == 0
    assert seen == [level]
    verbose, quiet = flags.count("-v"), flags.count("-q") + 2 * flags.count("-qq")
    capsys.readouterr()
    with console_logging(verbose, quiet):
        child = logging.getLogger(f"{LOGGER_NAME}.gateway")
        child.info("an info line")
        child.warning("a warning\nline")
    captured = capsys.readouterr()
    assert captured.out == ("an info line\n" if level <= logging.INFO else "")
    expected = "psmc-hil: warning: a warning line\n" if level <= logging.WARNING else ""
    assert captured.err == expected


@pytest.mark.parametrize("terminal", [False, True], ids=["piped", "terminal"])
@pytest.mark.parametrize(
    ("flags", "shown"),
    [([], {"warning", "error"}), (["-q"], {"warning", "error"}), (["-qq"], {"error"}),
     (["-v"], {"info", "warning", "error"})],
)
def test_a_warning_event_shows_unless_qq_and_an_info_event_only_on_a_terminal_or_with_v(
    flags: list[str], shown: set[str], terminal: bool, capsys: pytest.CaptureFixture[str]
) -> None:
    """A drive's "voltage lost" is a warning event: ``-q`` in CI (stdout piped) shows it."""
    shown = shown | ({"info"} if terminal and "-qq" not in flags and "-q" not in flags else set())
    verbose, quiet = flags.count("-v"), flags.count("-q") + 2 * flags.count("-qq")
    with console_logging(verbose, quiet, terminal=terminal):
        events = logging.getLogger(EVENTS)
        for level in ("info", "warning", "error"):
            getattr(events, level)(f"psmc-hil: {level}: cia402.node1: an event")
    lines = capsys.readouterr().err.splitlines()
    assert {line.split(":")[1].strip() for line in lines} == shown


def test_the_console_handler_lasts_one_command(capsys: pytest.CaptureFixture[str]) -> None:
    """The CLI's handler is gone after the command: the library (API, threads) stays quiet."""
    assert cli.main(["-v", "check-config", str(VIRTUAL)]) == 0
    capsys.readouterr()
    logging.getLogger(f"{LOGGER_NAME}.gateway").warning("after the command")
    assert capsys.readouterr() == ("", "")


def test_verbosity_after_the_command_counts_too(monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[int] = []
    monkeypatch.setattr(
        cli, "_check_config", lambda path: seen.append(logging.getLogger(LOGGER_NAME).level) or 0
    )
    assert cli.main(["check-config", str(VIRTUAL), "-q"]) == 0
    assert seen == [logging.WARNING]


def test_quiet_leaves_the_summary_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "q.mcap"
    assert cli.main(["--virtual", "-q", *SHORT, "--out", str(out)]) == 0
    assert "tracking (normal operation)" not in capsys.readouterr().out
    assert read_log(out).states["t"].size == 300


def test_bus_load_peak_is_never_below_the_mean() -> None:
    """2.5 s of steady traffic with a denser last half second: windows of exactly 1 s from the
    start leave that half second out, and gave a peak below the mean."""
    steady = list(range(0, 2_000_000_000, 1_000_000))
    dense = list(range(2_000_000_000, 2_500_000_001, 250_000))
    rx = np.zeros(len(steady) + len(dense), dtype=FRAME_DTYPE)
    rx["t_ns"] = steady + dense
    rx["dlc"] = 8
    load = bus_load(rx, np.zeros(0, dtype=FRAME_DTYPE), 1_000_000, 1.0)
    assert load.mean == pytest.approx(rx.size * 135e-6 / 2.5)
    assert load.peak >= load.mean
    # two windows of 1.25 s: the second holds 0.25 s steady and the dense 0.5 s
    second = (sum(t >= 1_250_000_000 for t in steady) + len(dense)) * 135e-6 / 1.25
    assert load.peak == pytest.approx(second, rel=1e-3)
