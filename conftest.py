"""pytest configuration for the whole repository (core tests and graph tests)."""

import os
import sys

# DDS stays on loopback for every test; a domain of our own so parallel runs do not hear others.
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', '73')
sys.path.insert(0, os.path.join(os.path.dirname(__file__), 'tests'))
