"""
The DDS domain of a test: a range of ids, split between the workers of one run.

``make test`` runs the tests in pytest-xdist workers, two tests at a time. Each test
process picks its domain from a key (the test's name and the pid, so that runs side by
side rarely meet); the workers of one run take disjoint slices of the range, so that two
tests running at once never share a domain. Without xdist, the whole range is one slice.
"""

import os


def domain_of(first, count, key):
    """
    Return the domain in ``first .. first + count - 1`` of ``key`` in this worker's slice.

    Worker ``k`` of ``n`` (``PYTEST_XDIST_WORKER`` ``gwk``, ``PYTEST_XDIST_WORKER_COUNT``)
    takes the ids ``first + k``, ``first + k + n``, ...
    """
    workers = int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1'))
    worker = int(os.environ.get('PYTEST_XDIST_WORKER', 'gw0').removeprefix('gw'))
    return first + worker + workers * (key % (count // workers))
