"""The DDS domain a benchmark flies in: one of its own, clear of the tests'."""

import os

FIRST_DOMAIN_ID = 210
DOMAIN_COUNT = 23


def bench_domain_id():
    """
    Return a domain in 210 .. 232, from the pid: two benchmarks side by side differ.

    The tests take 1 .. 100 in-process (``ros_helpers``) and 110 .. 209 with processes
    (``mission_helpers.domain_id_for``); a benchmark in their range was heard by a test's
    controller.
    """
    return FIRST_DOMAIN_ID + os.getpid() % DOMAIN_COUNT
