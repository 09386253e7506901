"""Test-session set-up: isolate live-ROS tests from other DDS participants on this machine."""

import os
import random

# Each pytest process gets its own DDS domain and stays on loopback, so that parallel runs
# (or a ROS system on the same host) do not see each other's topics.
os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(1, 100)))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
