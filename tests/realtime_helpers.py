"""What the real-time tests that are about something other than timing share.

This machine is shared and its host takes the CPUs away for milliseconds at a time, now and
then for over 20 ms (the README, "Real time on the virtual rig"): the rig then falls behind,
feedback goes missing and, as the rig catches up, the encoder can seem to jump (a CI run
stopped on ``encoder_jump``, 0.0132 rad in 2 periods, right after a 20.5 ms stall of the rig),
and the simulated drives, which see the gateway silent for as long, fault on their own SYNC or
RPDO watchdog (20 ms; EMCY 0x8130/0x8250), as real drives would. A test of the log, the bus or
the drives' other protection must not end on that, so its watchdogs are lax and the simulated
drives' are off; the watchdogs' own tests run in lockstep.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from psmc_hil.config_schema import Where
from psmc_hil.overrides import apply_overrides

#: The simulated drives (``rig.drives``, one entry per joint of configs/virtual.yaml) without
#: their SYNC and RPDO watchdogs.
QUIET_DRIVES = [{"sync_timeout": 0, "command_timeout": 0} for _ in range(2)]

#: Settings (``--set``) that no stall of this machine trips: missing feedback and overruns up
#: to 100 s, an encoder step up to the allowed maximum motor speed (10 000 rad/s, 15 times the
#: default), and no watchdog of the simulated drives.
LAX_SETTINGS: dict[str, Any] = {
    "watchdogs.feedback_missing_cycles": 100000,
    "watchdogs.overrun_streak": 100000,
    "watchdogs.max_motor_speed": 10000,
    "rig.drives": QUIET_DRIVES,
}


def _tree(settings: dict[str, Any]) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    apply_overrides(tree, settings.items(), Where(__file__, None, Path(__file__).parent))
    return tree


#: The same as top-level YAML keys, for a configuration file (``watchdogs:``, ``rig:``).
LAX_YAML = yaml.safe_dump(_tree(LAX_SETTINGS), default_flow_style=None, sort_keys=False)
