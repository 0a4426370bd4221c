"""MCAP schemas of the gateway's log (DESIGN.md "MCAP log"): ros2msg texts, topics, flags.

Every schema is a ``ros2msg`` text with its dependent definitions appended in the
ROS 2 "concatenated" style (``====`` separator lines and ``MSG: pkg/Name``), so
Foxglove and ``mcap_ros2.decoder.DecoderFactory`` decode the messages without plug-ins.
Messages are CDR (``psmc_hil.log.cdr``).

Field order of :data:`CYCLE_STATE_FIELDS` is the wire order of ``psmc_hil/msg/CycleState``;
the encoder, the numpy decoder and the schema text are all built from it.
"""

from __future__ import annotations

import enum
from typing import Final

#: MCAP schema encoding of every schema here.
SCHEMA_ENCODING: Final = "ros2msg"
#: MCAP message encoding of every channel here.
MESSAGE_ENCODING: Final = "cdr"

#: Topics.
TOPIC_CAN_RX: Final = "/can/rx"
TOPIC_CAN_TX: Final = "/can/tx"
TOPIC_STATE: Final = "/psmc/state"
TOPIC_EVENTS: Final = "/events"

#: Schema names.
FRAME_SCHEMA: Final = "can_msgs/msg/Frame"
CYCLE_STATE_SCHEMA: Final = "psmc_hil/msg/CycleState"
LOG_SCHEMA: Final = "rcl_interfaces/msg/Log"

#: Metadata record names.
METADATA_CONFIG: Final = "psmc_hil.config"
METADATA_DRIVES: Final = "psmc_hil.drives"
METADATA_RUN: Final = "psmc_hil.run"


class CycleFlag(enum.IntFlag):
    """Bits of ``CycleState.flags``: what was abnormal in this cycle."""

    #: At least one drive's TPDO did not arrive before the feedback deadline; its last
    #: value was used.
    FEEDBACK_MISSING = 1
    #: The allowable set was active: κ < 1 (eq. 31), f = κ f* is on the set's boundary.
    SATURATED = 2
    #: The driver's last-line torque clamp fired on some joint (must never happen when
    #: the control law honours eq. 30).
    CLAMP_FIRED = 4
    #: The commands of this cycle were sent after the cycle's deadline.
    DEADLINE_MISSED = 8
    #: The drives were not in Operation enabled; zero torque was commanded.
    DRIVES_NOT_ENABLED = 16
    #: The safe stop is in progress (zero torque, drives being disabled).
    SAFE_STOP = 32
    #: The logger dropped messages since the previous state record (real-time mode only).
    LOG_DROPS = 64


class LogLevel(enum.IntEnum):
    """``rcl_interfaces/msg/Log`` level constants."""

    DEBUG = 10
    INFO = 20
    WARN = 30
    ERROR = 40
    FATAL = 50


#: ``CycleState`` fields after the header, in wire order: (name, ros2msg type, size kind,
#: unit comment). Size kind: ``"1"`` a scalar, ``"n"`` one per Cartesian dimension,
#: ``"m"`` one per joint.
CYCLE_STATE_FIELDS: Final[tuple[tuple[str, str, str, str], ...]] = (
    ("cycle", "uint64", "1", "cycle index k since the loop started"),
    ("t", "float64", "1", "s, experiment time (the trajectory's time axis)"),
    ("q", "float64", "m", "rad, joint angles at the output axes"),
    ("p", "float64", "n", "m, end-effector position (forward kinematics of q)"),
    ("v", "float64", "n", "m/s, end-effector velocity (backward difference of p)"),
    ("p_d", "float64", "n", "m, desired position"),
    ("v_d", "float64", "n", "m/s, desired velocity (backward difference of p_d)"),
    ("f_star", "float64", "n", "N, unconstrained PSMC force f* (eq. 29b)"),
    ("f", "float64", "n", "N, commanded force f = kappa f* (eq. 31)"),
    ("tau_star", "float64", "m", "N·m, J^T f*"),
    ("tau", "float64", "m", "N·m, commanded joint torques J^T f (eq. 30)"),
    ("kappa", "float64", "1", "1, scale of the allowable set (eq. 31), 1 when inactive"),
    ("a", "float64", "n", "m·s, PSMC state a(k) (eq. 16, 29d)"),
    ("da", "float64", "n", "m·s, PSMC state nabla a(k) (eq. 29d)"),
    ("statusword", "uint16", "m", "CiA 402 statusword 0x6041 per joint"),
    ("position_raw", "int32", "m", "increments, position actual 0x6064 per joint"),
    ("torque_actual_raw", "int16", "m", "per mille of rated torque, 0x6077 per joint"),
    ("torque_cmd_raw", "int16", "m", "per mille of rated torque, target 0x6071 sent"),
    ("lateness_ns", "int64", "1", "ns, wake-up lateness against the cycle deadline"),
    ("compute_ns", "int64", "1", "ns, feedback complete to commands sent"),
    ("feedback_ns", "int64", "1", "ns, deadline to last feedback frame"),
    ("flags", "uint32", "1", "CycleFlag bits"),
)

_TIME_MSG = """\
MSG: builtin_interfaces/Time
# Time since the log's epoch (experiment start in lockstep, the clock's epoch in real time).
int32 sec
uint32 nanosec"""

_HEADER_MSG = """\
MSG: std_msgs/Header
# Standard metadata for higher-level stamped data types.
builtin_interfaces/Time stamp
# The CAN channel name of the run (bus.channel), constant per run.
string frame_id"""

_SEPARATOR = "=" * 80


def _concatenated(main: str, *deps: str) -> str:
    return "\n".join([main, *[f"{_SEPARATOR}\n{dep}" for dep in deps]]) + "\n"


FRAME_TEXT: Final = _concatenated(
    """\
# A CAN 2.0 frame as seen by the gateway (ros-industrial can_msgs/Frame).
# header.stamp: frame time (tx: handed to the bus; rx: received); equals the MCAP log time.
std_msgs/Header header
# 11- or 29-bit identifier
uint32 id
# remote transmission request
bool is_rtr
# 29-bit identifier
bool is_extended
# error frame (id carries the error class)
bool is_error
# data length code, 0..8
uint8 dlc
# payload; bytes beyond dlc are zero
uint8[8] data""",
    _HEADER_MSG,
    _TIME_MSG,
)


def _cycle_state_text() -> str:
    lines = [
        "# One cycle of the PSMC gateway loop (period T). Cartesian arrays have n entries,",
        "# joint arrays m entries, in Jacobian column order (config joints[]).",
        "# header.stamp: the cycle's deadline t_k (MCAP log time); frame_id: CAN channel.",
        "std_msgs/Header header",
    ]
    for name, typ, kind, unit in CYCLE_STATE_FIELDS:
        suffix = "" if kind == "1" else "[]"
        lines.append(f"# {unit}")
        lines.append(f"{typ}{suffix} {name}")
    return "\n".join(lines)


CYCLE_STATE_TEXT: Final = _concatenated(_cycle_state_text(), _HEADER_MSG, _TIME_MSG)

LOG_TEXT: Final = _concatenated(
    """\
# A gateway event: bring-up step, state change, fault, EMCY, watchdog trip, overrun.
uint8 DEBUG=10
uint8 INFO=20
uint8 WARN=30
uint8 ERROR=40
uint8 FATAL=50
# Event time; equals the MCAP log time.
builtin_interfaces/Time stamp
# One of the level constants above.
uint8 level
# Source of the event, e.g. "loop", "watchdog.feedback", "drive.1", "logger".
string name
# One line of text.
string msg
string file
string function
uint32 line""",
    _TIME_MSG,
)

#: schema name → schema text, for every schema the gateway writes.
SCHEMAS: Final[dict[str, str]] = {
    FRAME_SCHEMA: FRAME_TEXT,
    CYCLE_STATE_SCHEMA: CYCLE_STATE_TEXT,
    LOG_SCHEMA: LOG_TEXT,
}
