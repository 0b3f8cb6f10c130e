"""pytest configuration for the whole repository (core tests and graph tests).

DDS stays on loopback, and the test run takes a ROS domain of its own (``ACC_TEST_DOMAIN_ID``,
or one derived from the process id) so that parallel runs and a robot on the same host never
hear each other.  Child processes (acc-run, colcon-built executables) inherit both.
"""

import os
import sys

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = os.environ.get('ACC_TEST_DOMAIN_ID', str(1 + os.getpid() % 100))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), 'tests'))

from acc_common.runtime import clean_stale_shm, ensure_loopback  # noqa: E402  (domain first)

ensure_loopback()  # and discovery that reaches every participant on this host
clean_stale_shm()  # shared memory left by killed DDS participants of earlier runs
