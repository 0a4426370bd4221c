"""``psmc-hil replay``: table, JSON, compare, verify, plot, export, and bad files."""

from __future__ import annotations

import contextlib
import io
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import Writer
from replay_fixtures import Expected, write_law_log, write_pulse_log

from psmc_hil.replay.cli import main
from psmc_hil.replay.table import SCHEMA

E = Expected()
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def small_log(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("fuzz") / "small.mcap"
    write_pulse_log(path, Expected(cycles=600))
    return path.read_bytes()


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("cli")
    paths = {
        "pulse": folder / "pulse.mcap",
        "law": folder / "law.mcap",
        "tampered": folder / "tampered.mcap",
    }
    write_pulse_log(paths["pulse"])
    write_law_log(paths["law"], cycles=800)
    write_law_log(paths["tampered"], cycles=700, tamper=650)
    return paths


def _run(args: list[object], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("psmc-hil replay: error: ")
    assert "Traceback" not in err
    return lines[0]


# ----------------------------------------------------------------------------- output


def test_table(logs: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _run([logs["pulse"]], capsys)
    assert code == 0 and err == ""
    rows = dict(re.split(r"\s{2,}", line.strip(), maxsplit=1) for line in out.splitlines()[2:])
    assert out.splitlines()[0].strip() == "pulse.mcap"
    assert rows["cycles"] == "3000"
    assert rows["missed deadlines"] == "7"
    assert rows["bus load mean / peak [%]"] == "51.5 / 51.5"
    assert rows["max |tau2 (right)| / limit [N*m]"] == "29.50 / 30.00 (98.3 %)"
    assert rows["max |tau2 (right)| sent [N*m]"] == "29.40"
    assert "LOST chunks / kB" not in rows
    assert rows["kappa min / mean"] == "0.500 / 0.950"
    assert rows["tracking RMS / max [mm]"] == "0.200 / 0.200"
    assert rows["event 1 [s]"] == "torque_cut 1.000-1.500"
    assert rows["error at end [mm]"] == "20.000"
    assert rows["overshoot [mm]"] == "3.000"
    assert rows["recovery to 1 mm [s]"] == "0.300"
    assert rows["peak speed [m/s]"] == "0.500"
    assert rows["rest error mean / max [mm]"] == "0.200 / 0.200"
    assert rows["log events warn / error"] == "1 / 2"
    assert rows["safe stop"] == "watchdog.test: safe stop: test"


def test_json(logs: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run([logs["pulse"], "--json", "--tolerance", "0.005"], capsys)
    assert code == 0
    doc = json.loads(out)
    assert doc["schema"] == SCHEMA
    assert doc["file"] == "pulse.mcap"
    assert doc["read_report"].startswith("read 3.0 s of 3.0 s")
    assert set(doc) >= {
        "duration", "cycles", "period", "deadline_missed", "flags", "bus", "torques", "kappa",
        "tracking", "timing", "events", "rest", "tolerance", "log_events", "first_error",
        "stop_reason", "lost",
    }  # fmt: skip
    assert doc["lost"]["complete"] is True and doc["lost"]["bytes"] == 0
    assert doc["cycles"] == E.cycles and doc["tolerance"] == 0.005
    assert doc["bus"]["peak"] == pytest.approx(E.bus_peak, rel=1e-3)  # ≥ the mean
    assert doc["torques"][1] == {
        "joint": 1,
        "node_id": 2,
        "name": "right",
        "max_abs": 29.5,
        "max_abs_cmd": pytest.approx(29.4),
        "limit": 30.0,
        "ratio": pytest.approx(29.5 / 30),
    }
    (event,) = doc["events"]
    assert event["kind"] == "torque_cut" and event["source"] == "config+flags"
    assert event["error_at_end"] == pytest.approx(E.error_at_end)
    assert event["recovery_time"] == pytest.approx(0.15, abs=1.5e-3)
    assert doc["rest"]["mean"] == pytest.approx(E.rest)


def test_json_writes_null_for_unknown_values(
    logs: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, _ = _run([logs["law"], "--json"], capsys)
    assert code == 0
    doc = json.loads(out)
    assert doc["bus"]["mean"] is None  # the law log has no frames
    assert doc["torques"][0]["max_abs_cmd"] is None
    assert doc["torques"][0]["limit"] == 30.0  # from the logged configuration


def test_compare(logs: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(["--compare", logs["pulse"], logs["law"]], capsys)
    assert code == 0
    header = out.splitlines()[0].split()
    assert header == ["pulse.mcap", "law.mcap"]
    cycles = next(line for line in out.splitlines() if line.startswith("cycles "))
    assert cycles.split()[-2:] == ["3000", "800"]
    code, out, _ = _run([logs["pulse"], "--compare", logs["law"], "--json"], capsys)
    doc = json.loads(out)
    assert doc["schema"] == SCHEMA
    assert [log["file"] for log in doc["logs"]] == ["pulse.mcap", "law.mcap"]
    assert [log["cycles"] for log in doc["logs"]] == [3000, 800]


def test_compare_logs_of_the_same_name(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = tmp_path / "pulse.mcap"
    other.write_bytes(logs["pulse"].read_bytes())
    code, out, _ = _run(["--compare", logs["pulse"], other], capsys)
    assert code == 0
    assert out.splitlines()[0].split() == [str(logs["pulse"]), str(other)]


def test_verify(logs: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run([logs["law"], "--verify"], capsys)
    assert code == 0
    assert "verify: bit-exact: max deviation 0 " in out
    code, out, _ = _run([logs["tampered"], "--verify"], capsys)
    assert code == 1
    assert "verify: DEVIATES" in out
    assert "at cycle 650" in out
    code, out, _ = _run(["--compare", logs["law"], logs["tampered"], "--verify"], capsys)
    assert code == 1
    assert "law.mcap: verify: bit-exact" in out
    assert "tampered.mcap: verify: DEVIATES" in out


def test_a_lockstep_gateway_log_replays_bit_exactly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from psmc_hil.cli import main as psmc_hil_main

    log = tmp_path / "virtual.mcap"
    config = Path(__file__).resolve().parent.parent / "configs" / "virtual.yaml"
    assert (
        psmc_hil_main(["run", "--config", str(config), "--duration", "0.5", "--out", str(log)]) == 0
    )
    capsys.readouterr()
    code, out, _ = _run([log, "--verify"], capsys)
    assert code == 0
    assert "verify: bit-exact: max deviation 0 (tolerance 1e-09) over 500 cycles" in out
    rows = {line[:28].strip(): line[28:].strip() for line in out.splitlines()[2:]}
    assert rows["cycles"] == "500"
    assert rows["missed deadlines"] == "0"


def test_verify_result_in_the_json(
    logs: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = _run(
        ["--compare", logs["law"], logs["tampered"], "--verify", "--json"], capsys
    )
    assert code == 1 and err == ""
    exact, tampered = (log["verify"] for log in json.loads(out)["logs"])
    assert exact["ok"] is True and exact["max_deviation"] == 0.0
    assert (exact["checked"], exact["skipped"], exact["resets"]) == (600, 200, 2)
    assert tampered["ok"] is False
    assert tampered["deviations"]["f"]["cycle"] == 650
    assert tampered["deviations"]["f"]["max_abs"] == pytest.approx(1e-6, rel=1e-3)


def test_verify_without_a_usable_configuration(
    logs: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = _run([logs["pulse"], "--verify"], capsys)
    assert code == 2
    assert "cannot verify" in _one_error_line(err)


def test_plot(logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "fig7.png"
    code, _, err = _run(["--compare", logs["law"], logs["tampered"], "--plot", png], capsys)
    assert code == 0
    assert png.read_bytes()[:8] == PNG_MAGIC
    assert png.stat().st_size > 10_000
    assert f"plot written to {png}" in err


def test_plot_of_one_log_shows_the_torque_the_drives_report(logs: dict[str, Path]) -> None:
    from psmc_hil.replay.analysis import summarize
    from psmc_hil.replay.plot import build_figure
    from psmc_hil.replay.reader import read_log

    log = read_log(logs["pulse"])
    figure = build_figure([("pulse", log, summarize(log))])
    _, ax_e, ax_tau, _ = figure.axes
    lines = {line.get_label(): line for line in ax_tau.get_lines()}
    actual = lines["tau1 (left) actual (TPDO1)"]
    t, tau = actual.get_xdata(), actual.get_ydata()
    assert len(t) == E.cycles
    assert t[:2].tolist() == pytest.approx([1e-4, 1.1e-3])  # 100 µs after each cycle's stamp
    assert tau[(t > 1.1) & (t < 1.4)].tolist() == [0.0] * 300  # nothing arrives in the cut
    assert tau[0] == pytest.approx(33 * 0.3)
    assert "tau2 (right) actual (TPDO1)" in lines and "tau1 (left) commanded (law)" in lines
    limits = [line for line in ax_tau.get_lines() if line.get_label().startswith("±limit")]
    assert [round(line.get_ydata()[0], 6) for line in limits] == [30.0, -30.0]  # shared
    assert limits[0].get_label() == "±limit 30 N m (every joint)"
    assert len(ax_e.get_lines()) == 2 and ax_e.get_yscale() == "log"


def test_plot_without_matplotlib(
    logs: dict[str, Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    for name in [m for m in sys.modules if m.startswith("matplotlib")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    code, _, err = _run([logs["pulse"], "--plot", tmp_path / "x.png"], capsys)
    assert code == 2
    assert "pip install 'psmc-hil[plot]'" in _one_error_line(err)
    assert not (tmp_path / "x.png").exists()


def test_export(logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "frames.asc"
    code, _, err = _run([logs["pulse"], "--export", "asc", out], capsys)
    assert code == 0
    assert f"{E.frames} frames written to {out} (asc)" in err
    assert out.stat().st_size > 0


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_on_a_terminal(logs: dict[str, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    terminal = _Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    with contextlib.redirect_stdout(io.StringIO()) as out:
        assert main([str(logs["law"]), "--verify", "--json"]) == 0
    assert json.loads(out.getvalue())["verify"]["ok"] is True
    text = terminal.getvalue()
    assert "\rreading law.mcap: 100.0 %" in text
    assert "\rverifying law.mcap:   0.0 %" in text
    assert "\r\033[K" in text


# ----------------------------------------------------------------------------- usage errors


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ([], "give a log file"),
        (["{pulse}", "--compare", "{law}", "--export", "log", "x.log"], "--export takes one log"),
        (["{pulse}", "--export", "mf4", "x.mf4"], "unknown export format 'mf4'"),
        (["{pulse}", "--tolerance", "0"], "--tolerance must be > 0"),
        (["{pulse}", "--verify-tolerance", "-1"], "--verify-tolerance must be >= 0"),
    ],
)
def test_usage_errors(
    args: list[str],
    message: str,
    logs: dict[str, Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    code, _, err = _run([a.format(**{k: str(v) for k, v in logs.items()}) for a in args], capsys)
    assert code == 2
    assert message in _one_error_line(err)


# ----------------------------------------------------------------------------- bad files


def test_not_an_mcap_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "notes.mcap"
    bad.write_text("this is not a log\n")
    code, out, err = _run([bad], capsys)
    assert code == 2 and out == ""
    assert "not an MCAP file" in _one_error_line(err)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    code, _, err = _run([empty], capsys)
    assert code == 2
    _one_error_line(err)


def test_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = _run([tmp_path / "nope.mcap"], capsys)
    assert code == 2
    assert "nope.mcap" in _one_error_line(err)


def test_unknown_schema(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "foreign.mcap"
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("geometry_msgs/msg/Point", "ros2msg", b"float64 x")
        channel = writer.register_channel("/point", "cdr", schema)
        writer.add_message(channel, 1, b"\x00\x01\x00\x00" + bytes(8), 1)
        writer.finish()
    code, _, err = _run([path], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert "unknown channels ignored" in lines[0]
    assert "geometry_msgs/msg/Point" in lines[-1]
    _one_error_line(lines[-1])


def test_truncated_log_prints_the_recovery_line(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = logs["pulse"].read_bytes()
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(data[: len(data) * 6 // 10])
    code, out, err = _run([cut], capsys)
    assert code == 0
    assert err.startswith("killed.mcap: recovered ")
    assert "truncated" in err
    cycles = next(line for line in out.splitlines() if line.startswith("cycles "))
    assert 0 < int(cycles.split()[-1]) < E.cycles


def test_corrupt_chunk_prints_the_rest_then_fails(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = bytearray(logs["pulse"].read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(64)
    bad = tmp_path / "corrupt.mcap"
    bad.write_bytes(bytes(data))
    code, out, err = _run([bad], capsys)
    assert code == 2
    assert "cycles" in out  # the summary of what was recovered
    assert "LOST 1 chunk" in err
    assert err.strip().splitlines()[-1].startswith("psmc-hil replay: error: ")
    assert "Traceback" not in err


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    cut=st.floats(0.0, 1.0),
    at=st.floats(0.0, 1.0),
    junk=st.binary(min_size=1, max_size=64),
)
def test_mutated_logs_give_a_summary_or_one_error_line(
    small_log: bytes, tmp_path: Path, cut: float, at: float, junk: bytes
) -> None:
    data = bytearray(small_log[: max(1, int(len(small_log) * cut))])
    where = int(len(data) * at)
    data[where : where + len(junk)] = junk
    path = tmp_path / "mutated.mcap"
    path.write_bytes(bytes(data))
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main([str(path), "--json"])
    assert code in (0, 2)
    assert "Traceback" not in stderr.getvalue()
    if code == 0:
        json.loads(stdout.getvalue())
    else:
        assert stderr.getvalue().strip().splitlines()[-1].startswith("psmc-hil replay: error: ")


def test_console_script_bad_file_in_a_subprocess(tmp_path: Path) -> None:
    bad = tmp_path / "junk.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + bytes(100))
    result = subprocess.run(
        [str(Path(sys.executable).parent / "psmc-hil"), "replay", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith("psmc-hil replay: error: ")


# ----------------------------------------------------------------------------- plots, exports


@pytest.mark.parametrize(("name", "why"), [("x.foo", "suffix '.foo'"), ("A", "no suffix")])
def test_plot_with_a_bad_or_missing_suffix_is_a_usage_error(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, why: str
) -> None:
    code, out, err = _run([logs["pulse"], "--plot", tmp_path / name], capsys)
    assert code == 2 and out == ""
    assert why in _one_error_line(err) and ".png" in err
    assert list(tmp_path.iterdir()) == []


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_plot_dpi(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sizes = []
    for dpi in (40, 80):
        png = tmp_path / f"{dpi}.png"
        code, _, err = _run([logs["pulse"], "--plot", png, "--dpi", dpi], capsys)
        assert code == 0 and f"plot written to {png}" in err
        sizes.append(_png_size(png))
    assert sizes[1] == (2 * sizes[0][0], 2 * sizes[0][1])
    code, _, err = _run([logs["pulse"], "--plot", tmp_path / "x.png", "--dpi", 0], capsys)
    assert code == 2 and "--dpi" in _one_error_line(err)


def test_compare_plot_is_small_multiples_with_legends_outside_the_data(
    logs: dict[str, Path],
) -> None:
    from psmc_hil.replay.analysis import summarize
    from psmc_hil.replay.plot import build_figure
    from psmc_hil.replay.reader import read_log

    runs = []
    for name in ("pulse", "law"):
        log = read_log(logs[name])
        runs.append((f"{name}.mcap", log, summarize(log)))
    figure = build_figure(runs)
    figure.canvas.draw()
    grid = [figure.axes[i::2] for i in range(2)]  # columns: one per log
    assert len(figure.axes) == 8
    for row in range(4):
        left, right = grid[0][row], grid[1][row]
        assert left.get_shared_y_axes().joined(left, right)
        assert left.get_shared_x_axes().joined(left, right)
        legend = right.get_legend()
        assert legend is not None and grid[0][row].get_legend() is None
        box = legend.get_window_extent()
        for column in grid:  # the legend is outside every panel of its row
            assert box.x0 >= column[row].get_window_extent().x1
    texts = [t.get_text() for t in grid[1][2].get_legend().get_texts()]
    assert "torque cut (shaded)" in texts
    assert "±limit 30 N m (every joint)" in texts
    assert "tau1 (left) commanded (law)" in texts
    # the law log carries configs/virtual.yaml's controller (setting D); the pulse log none
    assert grid[1][0].get_title() == "K 80000 N/m, B 300 N s/m, L 100000 N/(m s), H 0.2 s"
    assert grid[0][0].get_title() == "pulse.mcap"


def test_export_prints_no_table_and_refuses_to_overwrite(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "frames.log"
    code, stdout, err = _run([logs["pulse"], "--export", "log", out], capsys)
    assert code == 0 and stdout == ""
    assert err == f"{E.frames} frames written to {out} (log)\n"
    before = out.read_bytes()
    code, _, err = _run([logs["pulse"], "--export", "asc", out], capsys)
    assert code == 2 and "use --force" in _one_error_line(err)
    assert out.read_bytes() == before
    code, _, err = _run([logs["pulse"], "--export", "log", logs["pulse"], "--force"], capsys)
    assert code == 2 and "is an input of this command" in _one_error_line(err)
    code, _, _ = _run([logs["pulse"], "--export", "asc", out, "--force"], capsys)
    assert code == 0 and out.read_bytes() != before


def test_export_to_stdout(
    logs: dict[str, Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    code, stdout, err = _run([logs["pulse"], "--export", "log", "-"], capsys)
    assert code == 0
    lines = stdout.splitlines()
    assert len(lines) == E.frames
    assert all(re.fullmatch(r"\(\d+\.\d{6}\) rig0 [0-9A-F]{3}#[0-9A-F]* [RT]", x) for x in lines)
    assert err == f"{E.frames} frames written to stdout (log)\n"
    assert list(tmp_path.iterdir()) == []  # no file named "-"
    code, _, err = _run([logs["pulse"], "--export", "blf", "-"], capsys)
    assert code == 2 and "binary" in _one_error_line(err)
