"""The CiA 301/402 facts of cia402/ against the standard's tables, and the host and the simulated
drive reading the same ones (issue 15: one object dictionary)."""

from __future__ import annotations

import canopen
import pytest

from cia402 import objects
from cia402.emcy import ERROR_CODES, EmcyCode, ErrorRegister, error_code_name
from cia402.objects import Command, State, decode_command, decode_state, is_disabling, state_bits
from drivers.cia402 import codec
from virtual_bus.drive_pdo import compile_layout
from virtual_bus.spec import DEFAULT_EDS

#: CiA 402 "command coding": controlword bits 3..0 → command (x = either).
COMMAND_CODING = (
    ("xx0x", Command.DISABLE_VOLTAGE),
    ("x01x", Command.QUICK_STOP),
    ("x110", Command.SHUTDOWN),
    ("0111", Command.SWITCH_ON),
    ("1111", Command.ENABLE_OPERATION),
)


def _matches(pattern: str, low: int) -> bool:
    bits = f"{low:04b}"
    return all(p in ("x", b) for p, b in zip(pattern, bits, strict=True))


@pytest.mark.parametrize("low", range(16))
def test_decode_command_follows_the_command_coding(low: int) -> None:
    (expected,) = [command for pattern, command in COMMAND_CODING if _matches(pattern, low)]
    for high in (0x0000, 0x0080, 0x0100, 0xFF70):  # fault reset, halt and the rest: not looked at
        assert decode_command(high | low) is expected


def test_is_disabling_is_the_decoded_command() -> None:
    disabling = {Command.DISABLE_VOLTAGE, Command.QUICK_STOP, Command.SHUTDOWN}
    for word in range(0x200):
        assert is_disabling(word) == (decode_command(word) in disabling)


@pytest.mark.parametrize("state", [s for s in State if s is not State.UNKNOWN])
def test_state_bits_decode_back_to_their_state(state: State) -> None:
    # Bits 4 (voltage), 7 (warning), 9 (remote) and above do not take part in the state coding.
    for extra in (0x0000, 0x0010, 0x0090, 0x1E10):
        assert decode_state(state_bits(state) | extra) is state


def test_every_named_emcy_code_has_its_standard_name() -> None:
    assert set(ERROR_CODES) == set(EmcyCode)
    assert error_code_name(EmcyCode.EXCESS_TEMPERATURE_DRIVE) == "excess temperature drive"
    assert error_code_name(EmcyCode.HEARTBEAT_ERROR) == "life guard error or heartbeat error"
    assert int(ErrorRegister.COMMUNICATION) == 0x10


def test_the_simulated_drives_default_pdos_are_the_hosts_layout() -> None:
    """The EDS the simulated drive runs from maps exactly the layout the host decodes."""
    od = canopen.import_od(str(DEFAULT_EDS), node_id=1)

    def raw(index: int, subindex: int) -> int:
        obj = od[index]
        var = obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[subindex]
        return int(var.default)

    layout = compile_layout(od, raw, lambda mapped: lambda: (), lambda i, s: lambda v: None)
    # TPDO2 is off (COB-ID bit 31) until the host's bring-up turns it on.
    tpdos = {tpdo.cob_id: tpdo.packer.format for tpdo in layout.tpdos}
    assert tpdos == {objects.COB_TPDO1 + 1: codec.TPDO1.format}
    rpdo = layout.rpdos[objects.COB_RPDO1 + 1]
    assert rpdo.unpacker.format == codec.RPDO1.format
    assert rpdo.objects == tuple((v.index, v.subindex) for v in objects.RPDO1_ENTRIES)
    for number, entries in ((0, objects.TPDO1_ENTRIES), (1, objects.TPDO2_ENTRIES)):
        mapping = od[objects.TPDO_MAP_BASE + number]
        assert [raw(mapping.index, sub) for sub in range(1, len(entries) + 1)] == [
            var.mapping_entry for var in entries
        ]


def test_entry_layouts_round_trip() -> None:
    """The 0x1016 entry the host writes is the one the simulated drive reads, and a PDO mapping
    entry splits back into the object it names."""
    entry = objects.consumer_heartbeat_entry(127, 300)
    assert entry == 0x007F012C
    assert objects.consumer_heartbeat_fields(entry) == (127, 300)
    for var in (*objects.TPDO1_ENTRIES, *objects.RPDO1_ENTRIES, objects.INTERPOLATION_PERIOD_INDEX):
        fields = (var.index, var.subindex, var.bits)
        assert objects.mapping_entry_fields(var.mapping_entry) == fields
