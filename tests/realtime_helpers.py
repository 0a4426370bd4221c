"""What the real-time tests that are about something other than timing share.

This machine is shared and its host takes the CPUs away for milliseconds at a time (the README,
"Real time on the virtual rig"): the rig then falls behind, feedback goes missing and, as the
rig catches up, the encoder can seem to jump (a CI run stopped on ``encoder_jump``, 0.0132 rad
in 2 periods, right after a 20.5 ms stall of the rig). A test of the log, the bus or the drives
must not end on that, so its watchdogs are lax; the watchdogs' own tests run in lockstep.
"""

from __future__ import annotations

#: Watchdogs no stall of this machine trips: missing feedback and overruns up to 100 s, an
#: encoder step up to the allowed maximum motor speed (10 000 rad/s, 15 times the default).
LAX_WATCHDOG_SETTINGS = {
    "watchdogs.feedback_missing_cycles": 100000,
    "watchdogs.overrun_streak": 100000,
    "watchdogs.max_motor_speed": 10000,
}
#: The same as YAML, for a configuration file.
LAX_WATCHDOGS = (
    "watchdogs: {"
    + ", ".join(f"{key.split('.')[1]}: {value}" for key, value in LAX_WATCHDOG_SETTINGS.items())
    + "}\n"
)
