"""psmc-hil sweep: the same rows on the local pool, on a Dask LocalCluster and alone; a killed
worker's points rerun; bad input exits 2 before any run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest
from mcap.reader import make_reader

import psmc_hil
from psmc_hil.cli import main
from psmc_hil.sweep_engine import dask_client, local_cluster, run_dask
from psmc_hil.sweep_plan import build_points, parse_grid
from psmc_hil.sweep_worker import flatten

ROOT = Path(__file__).resolve().parent.parent
VIRTUAL = ROOT / "configs" / "virtual.yaml"
CLI = [sys.executable, "-c", "import sys; from psmc_hil.cli import main; sys.exit(main())"]


def short_config(tmp_path: Path) -> Path:
    """The default rig with a short experiment: a power cut, a jump, 0.5 s in all."""
    path = tmp_path / "short.yaml"
    path.write_text(
        f"base: {VIRTUAL}\nscenario:\n  t0: -0.1\n  duration: 0.5\n  events:\n"
        "    - {kind: power_cut, start: 0.1, end: 0.2}\n"
        "    - {kind: jump, t: 0.25, offset: [0.01, 0.0]}\n",
        encoding="utf-8",
    )
    return path


def message_data(path: Path) -> list[tuple[str, bytes]]:
    with path.open("rb") as f:
        return [(ch.topic, bytes(m.data)) for _, ch, m in make_reader(f).iter_messages()]


GRID = ["--grid", "controller.H=0.05,0.2", "--grid", "controller.L=0,100000.0"]


def test_pool_dask_and_alone_give_the_same_rows(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = short_config(tmp_path)
    pool_dir = tmp_path / "pool"
    assert main(["sweep", "--config", str(config), *GRID, "--out", str(pool_dir),
                 "--workers", "2"]) == 0
    pool = pd.read_parquet(pool_dir / "results.parquet")
    assert list(pool["run"]) == ["0000", "0001", "0002", "0003"]
    assert list(pool["controller.H"]) == [0.05, 0.05, 0.2, 0.2]
    assert list(pool["controller.L"]) == [0, 100000.0, 0, 100000.0]
    assert (pool["exit_code"] == 0).all() and (pool["trip"] == "").all()
    assert pool["torque_within_limit"].all() and (pool["safe_stop"] == "none").all()
    assert (pool_dir / "metrics.png").stat().st_size > 10_000
    assert "summary.tracking.rms" in pool and "summary.events.0.overshoot" in pool
    assert "summary.torques.1.ratio" in pool and "summary.rest" in pool  # too short to rest
    assert "summary.stop_reason" not in pool

    with local_cluster(2) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        dask_dir = tmp_path / "dask"
        assert main(["sweep", "--config", str(config), *GRID, "--out", str(dask_dir),
                     "--scheduler", cluster.scheduler_address]) == 0
    dask = pd.read_parquet(dask_dir / "results.parquet")
    pd.testing.assert_frame_equal(dask, pool)

    # Point 0001 alone, from the command line: the same log and the same summary numbers.
    alone = tmp_path / "alone.mcap"
    assert main(["run", "--config", str(config), "--virtual", "--set", "controller.H=0.05",
                 "--set", "controller.L=100000.0", "--out", str(alone)]) == 0
    capsys.readouterr()
    assert main(["replay", str(alone), "--json"]) == 0
    summary = flatten(json.loads(capsys.readouterr().out), "summary")
    row = pool.iloc[1]
    assert {k: row[k] for k in summary} == pytest.approx(summary, nan_ok=True, rel=0, abs=0)
    expected = message_data(alone)
    assert message_data(pool_dir / "runs" / "0001.mcap") == expected
    assert message_data(dask_dir / "runs" / "0001.mcap") == expected


def test_no_frames_logs_the_same_states_without_frames(tmp_path: Path) -> None:
    config = short_config(tmp_path)
    full, lean = tmp_path / "full.mcap", tmp_path / "lean.mcap"
    assert psmc_hil.run(config, out=full).exit_code == 0
    assert psmc_hil.run(config, out=lean, log_frames=False).exit_code == 0
    kept = ("/psmc/state", "/events")
    assert {t for t, _ in message_data(lean)} == set(kept)
    assert message_data(lean) == [(t, d) for t, d in message_data(full) if t in kept]


def descendants(pid: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def test_a_pool_worker_killed_mid_sweep_has_its_points_rerun(tmp_path: Path) -> None:
    config = short_config(tmp_path)
    out = tmp_path / "sweep"
    proc = subprocess.Popen(
        [*CLI, "sweep", "--config", str(config), "--grid", "controller.H=0.05,0.1,0.2,0.3",
         "--duration", "1", "--out", str(out), "--workers", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        deadline = time.monotonic() + 120
        while not list((out / "runs").glob("*.mcap")) and time.monotonic() < deadline:
            time.sleep(0.05)
        # The pool's workers are the forkserver's children (grandchildren of the sweep).
        workers = [p for child in descendants(proc.pid) for p in descendants(child)]
        assert workers, "no pool worker found"
        os.kill(workers[0], signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    rows = pd.read_parquet(out / "results.parquet")
    assert list(rows["controller.H"]) == [0.05, 0.1, 0.2, 0.3]
    assert (rows["exit_code"] == 0).all(), rows[["run", "exit_code", "error"]]
    assert "4 runs: 4 done, 0 safe stops, 0 without a result" in stdout


def test_a_dask_worker_killed_mid_sweep_has_its_point_rerun(tmp_path: Path) -> None:
    config = short_config(tmp_path)
    points = build_points(config, [parse_grid("controller.H=0.05,0.2")], duration=1.5)
    runs = tmp_path / "runs"
    runs.mkdir()
    with local_cluster(2) as cluster, dask_client(cluster.scheduler_address) as client:
        pids = list(client.run(os.getpid).values())

        def kill_one() -> None:
            while not list(runs.glob("*.mcap")):
                time.sleep(0.05)
            os.kill(pids[0], signal.SIGKILL)

        killer = threading.Thread(target=kill_one)
        killer.start()
        rows = run_dask(points, str(runs), client, lambda _row: None)
        killer.join()
    assert [r["exit_code"] for r in rows] == [0, 0], [r["error"] for r in rows]
    assert [r["controller.H"] for r in rows] == [0.05, 0.2]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--grid", "controller.KK=1,2"], "controller.KK: unknown key"),
        (["--grid", "controller.K=abc,1"], "controller.K: "),
        (["--grid", "controller.K=-1,1"], "controller.K: must be > 0, got -1"),
        (["--grid", "controller.K="], "--grid controller.K=: empty grid value"),
        (["--grid", "controller.K=1,,2"], "empty grid value"),
        ([], "give at least one --grid"),
        (["--grid", "controller.K=1", "--grid", "controller.K=2"], "swept twice"),
        (["--grid", "controller.K=1", "--seeds", "0"], "--seeds must be >= 1"),
        (["--grid", "controller.K=1", "--workers", "0"], "--workers must be >= 1"),
        (["--grid", "controller.K=1", "--scheduler", "tcp://127.0.0.1:9"],
         "--scheduler tcp://127.0.0.1:9: cannot reach the Dask scheduler"),
    ],
)
def test_bad_input_exits_2_with_one_line_before_any_run(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sweep"
    code = main(["sweep", "--config", str(VIRTUAL), *args, "--out", str(out)])
    assert code == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert message in err
    assert not (out / "runs").exists()


def test_an_existing_output_folder_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "keep.txt").write_text("mine")
    code = main(["sweep", "--config", str(VIRTUAL), "--grid", "controller.K=1",
                 "--out", str(tmp_path)])
    assert code == 2
    assert "exists and is not an empty folder" in capsys.readouterr().err
    assert (tmp_path / "keep.txt").read_text() == "mine"
