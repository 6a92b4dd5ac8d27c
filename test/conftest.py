"""
The order in which ``make test`` hands the tests to its two workers.

Tests marked ``wall_clock`` fly on the wall clock: they take their minutes of real time
whatever the load, using little CPU. They go first, so that they run beside the other
worker's CPU-bound tests rather than after them; the rest keep their order. With
``--dist worksteal`` (the Makefile) a worker that runs out takes tests from the other's
queue, so neither idles at the end while the other still has minutes of tests queued
(with ``--dist load``: one worker done at 553 s, the other at 770 s, on
``test_sim_time``'s tests).
"""


def pytest_collection_modifyitems(items):
    """Move the ``wall_clock`` tests to the front, keeping every other test's order."""
    items.sort(key=lambda item: item.get_closest_marker('wall_clock') is None)
