"""A seeded slice of tools/fault_campaign.py: random fault mixes on the lockstep rig, and the
safe stop's promises checked for every run (exit 0 or 3, a readable log, no torque beyond its
limit, a disabling last controlword to every drive whose bus worked)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

TOOL = Path(__file__).resolve().parent.parent / "tools" / "fault_campaign.py"


def load_tool() -> ModuleType:
    spec = importlib.util.spec_from_file_location("fault_campaign", TOOL)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["fault_campaign"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_a_seeded_slice_of_the_campaign_has_no_violation(tmp_path: Path) -> None:
    tool = load_tool()
    outcomes = tool.campaign(range(3), 0.5, tmp_path)
    assert [o.violations for o in outcomes] == [[]] * 3
    assert any(o.safe_stop for o in outcomes)


def test_the_checks_catch_an_enabled_drive(tmp_path: Path) -> None:
    """The rule can fail: a log whose last RPDO to node 2 enables it is a violation."""
    tool = load_tool()
    from test_gateway import run

    code, out = run(tmp_path, "", duration=0.3)
    assert code == 0
    assert tool.check_log(out, code, 0).violations == []
    from psmc_hil.replay import reader

    real = reader.read_log

    def tampered(path: Path) -> object:
        log = real(path)
        tx = log.frames_tx
        last = max(i for i in range(len(tx)) if tx["id"][i] in (0x202, 0x602))
        tx["id"][last] = 0x202
        tx["dlc"][last] = 4
        tx["data"][last][:4] = [0x0F, 0x00, 0x10, 0x00]
        return log

    reader.read_log = tampered  # type: ignore[assignment]
    try:
        violations = tool.check_log(out, code, 0).violations
    finally:
        reader.read_log = real
    assert violations == [
        violations[0]
    ] and violations[0].startswith("node 2: last controlword 0x000F by RPDO")
