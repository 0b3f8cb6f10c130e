"""How a drive of the simulator ended: its exit code and the ``ended`` of its JSON report.

acc-run (and any other harness) learns why a drive ended from these, never from the text of a
log line or an error message.  No ROS import.
"""

from __future__ import annotations

#: The drive ran to its last sample.
COMPLETE = 'complete'
#: The ego touched its lead; the drive ended at that sample.
COLLISION = 'collision'
#: The graph did not connect before ``t_0`` (a harness may start it again with fresh processes).
START_FAILED = 'start_failed'
#: Anything else that stopped the drive (a stalled command, lagging consumers, bad input).
FAILED = 'failed'

#: The simulator's process exit code for each way a drive ends.
EXIT_CODES = {COMPLETE: 0, FAILED: 1, COLLISION: 3, START_FAILED: 4}
EXIT_COLLISION = EXIT_CODES[COLLISION]
EXIT_START_FAILED = EXIT_CODES[START_FAILED]
#: How a drive ended, from the simulator's exit code.
ENDED_BY_CODE = {code: ended for ended, code in EXIT_CODES.items()}
