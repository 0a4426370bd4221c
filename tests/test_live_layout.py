"""configs/foxglove/psmc-hil-layout.json: a Foxglove layout (the app's "Import from file"
shape: ``configById`` and a ``layout`` tree of splits) whose every panel is placed, whose plots
name fields that /psmc/state's advertised schema has, and whose error script feeds its plot."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from psmc_hil.log import schemas
from psmc_hil.package_data import configs_dir

LAYOUT = Path(__file__).resolve().parent.parent / "configs" / "foxglove" / "psmc-hil-layout.json"
STATE_FIELDS = {
    m.group(2): m.group(1).endswith("[]")
    for m in re.finditer(r"^(\w+(?:\[\])?) (\w+)$", schemas.CYCLE_STATE_TEXT.split("=" * 80)[0],
                         re.M)
}
CARTESIAN = {"p", "v", "p_d", "v_d", "f_star", "f", "a", "da"}  # n = 2; the joints: m = 2


def _leaves(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) <= {"first", "second", "direction", "splitPercentage"}, node
    assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
    return _leaves(node["first"]) + _leaves(node["second"])


def _paths(config: dict[str, Any]) -> list[str]:
    found = []
    for series in config.get("paths", []):
        assert set(series) >= {"value", "enabled", "timestampMethod"}, series
        found += [series["value"], *([series["xValuePath"]] if "xValuePath" in series else [])]
    if "xAxisPath" in config:
        found.append(config["xAxisPath"]["value"])
    return found


def test_every_panel_is_placed_once_and_of_a_known_kind() -> None:
    layout = json.loads(LAYOUT.read_text(encoding="utf-8"))
    assert set(layout) == {
        "configById", "globalVariables", "userNodes", "linkedGlobalVariables",
        "playbackConfig", "layout",
    }
    leaves = _leaves(layout["layout"])
    assert sorted(leaves) == sorted(layout["configById"])
    assert {panel.split("!")[0] for panel in leaves} == {"Plot", "RosOut"}
    events = [c for k, c in layout["configById"].items() if k.startswith("RosOut!")]
    assert [c["topicToRender"] for c in events] == [schemas.TOPIC_EVENTS]


def test_plots_name_fields_of_the_cycle_state_and_the_error_script() -> None:
    layout = json.loads(LAYOUT.read_text(encoding="utf-8"))
    (script,) = layout["userNodes"].values()
    source = script["sourceCode"]
    output = re.search(r'export const output = "(/studio_script/\w+)";', source)
    assert output and f'export const inputs = ["{schemas.TOPIC_STATE}"];' in source
    declared = re.search(r"type Output = \{([^}]*)\}", source)
    assert declared
    script_fields = {f.split(":")[0].strip() for f in declared.group(1).split(";") if f.strip()}
    named = [p for c in layout["configById"].values() for p in _paths(c)]
    assert named
    for path in named:
        topic, _, field = path.partition(".")
        if topic == output.group(1):
            assert field in script_fields, path
            continue
        assert topic == schemas.TOPIC_STATE, path
        found = re.fullmatch(r"(\w+)(?:\[(\d)\])?", field)
        assert found and found.group(1) in STATE_FIELDS, path
        assert STATE_FIELDS[found.group(1)] == (found.group(2) is not None), path
        assert found.group(2) is None or int(found.group(2)) < 2, path
    assert {p.partition(".")[2].split("[")[0] for p in named} >= {"p", "p_d", "tau", "kappa"}


def test_the_layout_ships_with_the_configurations() -> None:
    assert (configs_dir() / "foxglove" / "psmc-hil-layout.json").is_file()
