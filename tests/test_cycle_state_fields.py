"""CYCLE_STATE_FIELDS is the one list of CycleState fields: the record and the encoder follow it."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from psmc_hil.log import cdr, records
from psmc_hil.log.records import CycleRecord
from psmc_hil.log.schemas import CYCLE_STATE_FIELDS

NAMES = [name for name, _typ, _kind, _unit in CYCLE_STATE_FIELDS]


def _record_slots() -> list[str]:
    """CycleRecord.__slots__ as written in its source (a compiled class has no __slots__)."""
    tree = ast.parse(Path(records.__file__).parent.joinpath("records.py").read_text("utf-8"))
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "CycleRecord")
    for node in cls.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "__slots__":
            return list(ast.literal_eval(node.value))
    raise AssertionError("CycleRecord has no __slots__")


def test_the_record_s_slots_are_the_schema_s_fields() -> None:
    # mypyc needs the slots spelled out; n and m are the record's shape, not fields.
    slots = _record_slots()
    assert sorted(slots) == sorted([*NAMES, "n", "m"])


def test_a_new_record_has_every_field_in_its_schema_size() -> None:
    rec = CycleRecord(3, 2)
    for name, _typ, kind, _unit in CYCLE_STATE_FIELDS:
        value = getattr(rec, name)
        if kind == "1":
            assert isinstance(value, int | float), name
        else:
            assert len(value) == {"n": 3, "m": 2}[kind], name
    assert rec.shape_errors() == []


def test_every_field_reaches_the_wire_in_schema_order() -> None:
    # Each field gets values no other field has; the decoder is built from the same list.
    n, m = 2, 3
    rec = CycleRecord(n, m)
    expected = {}
    for i, (name, typ, kind, _unit) in enumerate(CYCLE_STATE_FIELDS):
        size = 1 if kind == "1" else n if kind == "n" else m
        values = [10 * i + j + (0.5 if typ == "float64" else 0) for j in range(size)]
        setattr(rec, name, values[0] if kind == "1" else values)
        expected[name] = values
    enc = cdr.CycleStateEncoder(n, m, "c")
    row = np.frombuffer(enc.record(1, 1, 0, rec, extra_flags=0x40), enc.layout.record_dtype())[0]
    for name, values in expected.items():
        got = np.atleast_1d(row[name]).tolist()
        want = [values[0] | 0x40] if name == "flags" else values
        assert got == pytest.approx(want), name


@pytest.mark.parametrize("name", [n for n, _t, kind, _u in CYCLE_STATE_FIELDS if kind != "1"])
def test_a_field_of_the_wrong_size_is_named(name: str) -> None:
    rec = CycleRecord(2, 2)
    setattr(rec, name, [0, 0, 0])
    assert rec.shape_errors() == [f"{name} has 3 entries, {_kind(name)} = 2"]
    with pytest.raises(cdr.CdrError, match=f"{name} has 3 entries"):
        cdr.CycleStateEncoder(2, 2, "c").record(1, 1, 0, rec)


def _kind(name: str) -> str:
    return next(kind for n, _t, kind, _u in CYCLE_STATE_FIELDS if n == name)
