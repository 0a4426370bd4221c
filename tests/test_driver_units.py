"""Unit conversions, settings validation, bus load, EMCY names, statusword decoding (no bus)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cia402 import objects
from cia402.emcy import error_code_name
from cia402.objects import State, decode_state
from drivers.cia402.busload import bus_load, check_bus_load, frame_bits
from drivers.cia402.emcy import decode_emcy
from drivers.cia402.settings import DriveSettings, JointConfig, interpolation_period
from drivers.cia402.units import JointUnits
from drivers.errors import BusLoadError, DriveConfigError, FrameError, UnitError

CPR = 131072
GEAR = 100.0
RATED_mNm = 1270


def units(sign: int = 1, offset: float = 0.0, efficiency: float = 1.0) -> JointUnits:
    return JointUnits(CPR, GEAR, sign, offset, RATED_mNm, efficiency)


# --- position ------------------------------------------------------------------------
@settings(max_examples=200, deadline=None)
@given(
    angle=st.floats(-3.0, 3.0),
    sign=st.sampled_from([1, -1]),
    offset=st.floats(-1.0, 1.0),
)
def test_angle_increments_round_trip(angle: float, sign: int, offset: float) -> None:
    u = units(sign, offset)
    raw = u.increments(angle)
    assert abs(u.angle(raw) - angle) <= u.rad_per_count() / 2 + 1e-12


def test_one_motor_revolution_is_one_over_gear_of_an_output_revolution() -> None:
    u = units()
    assert u.angle(0) == 0.0
    assert u.angle(CPR) == pytest.approx(2 * math.pi / GEAR)
    assert units(sign=-1).angle(CPR) == pytest.approx(-2 * math.pi / GEAR)
    assert units(offset=0.5).angle(0) == 0.5


@pytest.mark.parametrize("sign", [1, -1])
def test_angle_stays_continuous_across_int32_wrap_both_ways(sign: int) -> None:
    u = units(sign)
    step = 1 << 28
    raw = (1 << 31) - 3 * step  # close below the int32 maximum
    angles = []
    counts = []
    count = raw
    for _ in range(8):  # forward across +2^31 → −2^31
        counts.append(count)
        wrapped = ((count + (1 << 31)) % (1 << 32)) - (1 << 31)
        angles.append(u.angle(wrapped))
        count += step
    for _ in range(8):  # and back
        count -= step
        counts.append(count)
        wrapped = ((count + (1 << 31)) % (1 << 32)) - (1 << 31)
        angles.append(u.angle(wrapped))
    expected = [sign * c * 2 * math.pi / (CPR * GEAR) for c in counts]
    assert angles == pytest.approx(expected, rel=1e-12)
    assert any(c > (1 << 31) for c in counts)  # the wrap really happened


def test_reset_tracking_forgets_turns() -> None:
    u = units()
    u.angle((1 << 31) - 1)
    after_wrap = u.angle(-(1 << 31))
    assert after_wrap > 0
    u.reset_tracking()
    assert u.angle(-(1 << 31)) < 0


def test_increments_refuse_non_finite() -> None:
    with pytest.raises(UnitError):
        units().increments(math.nan)


# --- torque ------------------------------------------------------------------------
@settings(max_examples=200, deadline=None)
@given(
    torque=st.floats(-120.0, 120.0),
    sign=st.sampled_from([1, -1]),
    efficiency=st.floats(0.5, 1.0),
)
def test_torque_round_trip_within_half_a_permille(
    torque: float, sign: int, efficiency: float
) -> None:
    u = units(sign, efficiency=efficiency)
    permille = u.permille(torque)
    half_permille = 0.5e-3 * RATED_mNm * 1e-3 * GEAR * efficiency
    assert abs(u.torque(permille) - torque) <= half_permille + 1e-12


def test_torque_scaling_goes_through_gear_and_efficiency_to_motor_rated_torque() -> None:
    # 12.7 N·m at the output = 0.127 N·m at the motor = 100 ‰ of 1.27 N·m
    assert units().permille(12.7) == 100
    assert units(sign=-1).permille(12.7) == -100
    # with 80 % efficiency the motor must give more: 125 ‰
    assert units(efficiency=0.8).permille(12.7) == 125


def test_torque_saturates_to_int16() -> None:
    assert units().permille(1e9) == 32767
    assert units().permille(-1e9) == -32768


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_torque_refuses_non_finite(bad: float) -> None:
    with pytest.raises(UnitError):
        units().permille(bad)


def test_max_torque_rounds_down_so_the_torque_sent_never_exceeds_the_limit() -> None:
    u = units()
    assert u.max_torque_permille(12.7) == 100
    assert u.max_torque_permille(12.71) == 100
    assert u.max_torque_permille(12.83) == 101
    assert u.torque(u.max_torque_permille(30.0)) <= 30.0
    assert u.torque(u.max_torque_permille(30.0) + 1) > 30.0
    assert u.max_torque_permille(1e9) == 65535
    with pytest.raises(UnitError):
        u.max_torque_permille(0.0)


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"counts_per_rev": 0}, "counts_per_rev"),
        ({"gear_ratio": -1.0}, "gear_ratio"),
        ({"sign": 0}, "sign"),
        ({"offset": math.nan}, "offset"),
        ({"rated_torque_mNm": 0}, "rated torque"),
        ({"efficiency": 1.5}, "efficiency"),
    ],
)
def test_units_refuse_bad_parameters(kwargs: dict[str, float], word: str) -> None:
    args: dict[str, float] = {
        "counts_per_rev": CPR,
        "gear_ratio": GEAR,
        "sign": 1,
        "offset": 0.0,
        "rated_torque_mNm": RATED_mNm,
        "efficiency": 1.0,
    }
    args.update(kwargs)
    with pytest.raises(DriveConfigError, match=word):
        JointUnits(**args)  # type: ignore[arg-type]


# --- settings ----------------------------------------------------------------------
def joint(**kwargs: object) -> JointConfig:
    fields: dict[str, object] = {
        "name": "left",
        "node_id": 1,
        "counts_per_rev": CPR,
        "gear_ratio": GEAR,
        "sign": 1,
        "offset": 0.0,
        "torque_limit": 30.0,
    }
    fields.update(kwargs)
    return JointConfig(**fields)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"node_id": 0}, "node_id"),
        ({"node_id": 128}, "node_id"),
        ({"counts_per_rev": 1.5}, "counts_per_rev"),
        ({"gear_ratio": 0.0}, "gear_ratio"),
        ({"sign": 2}, "sign"),
        ({"offset": math.inf}, "offset"),
        ({"torque_limit": -1.0}, "torque_limit"),
        ({"efficiency": 0.0}, "efficiency"),
    ],
)
def test_joint_config_refuses_bad_fields(kwargs: dict[str, object], word: str) -> None:
    with pytest.raises(DriveConfigError, match=word):
        joint(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"period_s": 0.0}, "period_s"),
        ({"heartbeat_period_s": 0.0505}, "whole number of ms"),
        ({"heartbeat_timeout_s": 0.05}, "must exceed"),
        ({"on_fault": "ignore"}, "on_fault"),
        ({"reset_retries": -1}, "reset_retries"),
        ({"bus_load_ceiling": 1.5}, "bus_load_ceiling"),
        ({"bitrate": 0}, "bitrate"),
        ({"period_s": 0.0000001}, "0x60C2"),
    ],
)
def test_drive_settings_refuse_bad_fields(kwargs: dict[str, object], word: str) -> None:
    with pytest.raises(DriveConfigError, match=word):
        DriveSettings(**kwargs)  # type: ignore[arg-type]


def test_interpolation_period_is_value_and_exponent() -> None:
    assert interpolation_period(0.001) == (1, -3)
    assert interpolation_period(0.004) == (4, -3)
    assert interpolation_period(0.0005) == (5, -4)
    assert DriveSettings().heartbeat_ms == 50


# --- bus load ----------------------------------------------------------------------
def test_frame_bits_worst_case() -> None:
    assert frame_bits(0) == 55
    assert frame_bits(8) == 135
    with pytest.raises(DriveConfigError):
        frame_bits(9)


def test_default_two_drive_load_is_515_bit_times_per_ms() -> None:
    load = bus_load(2, 0.001, 1_000_000)
    assert load.bits_per_period == 515
    assert load.load == pytest.approx(0.515)
    with_heartbeats = bus_load(2, 0.001, 1_000_000, heartbeat_period_s=0.05)
    assert with_heartbeats.load == pytest.approx(0.515 + 2 * 65 / 0.05 / 1e6)
    assert bus_load(2, 0.001, 1_000_000, tpdo2=True).bits_per_period == 515 + 2 * 95


def test_load_above_ceiling_is_refused_with_the_figure() -> None:
    load = bus_load(4, 0.001, 1_000_000)  # 55 + 4 * 230 = 975 bit times per ms
    with pytest.raises(BusLoadError, match=r"bus load 97\.5 % exceeds the ceiling 80\.0 %"):
        check_bus_load(load, 0.8)
    check_bus_load(load, 1.0)


# --- EMCY and states -----------------------------------------------------------------
def test_emcy_names_exact_then_range_then_unknown() -> None:
    assert error_code_name(0x2310) == "continuous over-current"
    assert error_code_name(0x3220) == "DC link under-voltage"
    assert error_code_name(0x8130) == "life guard error or heartbeat error"
    assert error_code_name(0x4999) == "generic temperature error"
    assert error_code_name(0x4213) == "device temperature error"
    assert error_code_name(0xFF42) == "device specific error"
    assert error_code_name(0xA000) == "unknown error"


def test_decode_emcy() -> None:
    emcy = decode_emcy(2, bytes([0x10, 0x23, 0x03, 1, 2, 3, 4, 5]))
    assert (emcy.node, emcy.code, emcy.register, emcy.vendor) == (
        2,
        0x2310,
        3,
        b"\x01\x02\x03\x04\x05",
    )
    assert emcy.describe() == "EMCY 0x2310 continuous over-current (register 0x03)"
    assert not emcy.is_reset
    assert decode_emcy(2, bytes(8)).is_reset
    with pytest.raises(FrameError):
        decode_emcy(2, bytes(7))


@pytest.mark.parametrize(
    ("statusword", "state"),
    [
        (0x0000, State.NOT_READY_TO_SWITCH_ON),
        (0x0250, State.SWITCH_ON_DISABLED),
        (0x0231, State.READY_TO_SWITCH_ON),
        (0x0233, State.SWITCHED_ON),
        (0x0237, State.OPERATION_ENABLED),
        (0x1637, State.OPERATION_ENABLED),  # high bits do not matter
        (0x0217, State.QUICK_STOP_ACTIVE),
        (0x021F, State.FAULT_REACTION_ACTIVE),
        (0x0218, State.FAULT),
        (0x0001, State.UNKNOWN),
    ],
)
def test_decode_state(statusword: int, state: State) -> None:
    assert decode_state(statusword) is state


def test_mapping_entries_and_cst_bit() -> None:
    assert objects.POSITION_ACTUAL.mapping_entry == 0x60640020
    assert objects.CONTROLWORD.mapping_entry == 0x60400010
    assert objects.Mode.CYCLIC_SYNC_TORQUE.supported_bit == 1 << 9
