"""tools/freeze_tree.py, which imitates a stall of the host: every process of the command's
tree stops at once (a grandchild too), the clocks run on, and its exit code is the command's."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

TOOL = Path(__file__).resolve().parent.parent / "tools" / "freeze_tree.py"
#: A grandchild (the command's own child) that notes its longest gap between two clock
#: readings over 1.2 s, then the command exits 7.
COMMAND = """
import subprocess, sys
probe = '''
import time
end = time.monotonic_ns() + 1_200_000_000
last, gap = time.monotonic_ns(), 0
while last < end:
    now = time.monotonic_ns()
    gap, last = max(gap, now - last), now
print(gap)
'''
print(subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True).stdout)
sys.exit(7)
"""


def test_the_whole_tree_stands_still_for_the_stall_and_the_exit_code_is_the_commands() -> None:
    done = subprocess.run(
        [sys.executable, str(TOOL), "--stall", "40", "40", "--every", "0.3", "0.4", "--",
         sys.executable, "-c", COMMAND],
        capture_output=True, text=True, timeout=60,
    )
    assert done.returncode == 7, done.stderr
    assert int(done.stdout.split()[0]) >= 35_000_000  # the grandchild lost ~40 ms at once
    stalls = int(done.stderr.split("freeze_tree: ")[1].split()[0])
    assert stalls >= 2


def test_no_command_is_a_usage_error() -> None:
    done = subprocess.run([sys.executable, str(TOOL), "--"], capture_output=True, text=True)
    assert done.returncode == 2 and "no command given" in done.stderr
