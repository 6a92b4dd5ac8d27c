"""
Helpers of the multi-process tests: a DDS domain of the test's own, kept on loopback.

Every test process and every node it starts gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
(nothing leaves loopback) and a ``ROS_DOMAIN_ID`` derived from the test name and the pid,
so that runs side by side don't hear each other.
"""

import os
import zlib

FIRST_DOMAIN_ID = 110
DOMAIN_COUNT = 100
"""Domains ``110 .. 209``: valid for Fast DDS (ids above 232 overflow its port range)."""


def domain_id_for(name):
    """Return a domain id of the test ``name`` in this process (stable within a run)."""
    return FIRST_DOMAIN_ID + zlib.crc32(f'{name}:{os.getpid()}'.encode()) % DOMAIN_COUNT


def ros_environment(domain_id, base=None):
    """Return a copy of ``base`` (default ``os.environ``) with DDS kept on this machine."""
    env = dict(os.environ if base is None else base)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env.pop('ROS_STATIC_PEERS', None)
    env['PYTHONUNBUFFERED'] = '1'
    return env
