"""
Which executor spins the nodes: the package's lean one, or rclpy's stock one.

``ServiceDeskExecutor`` (a ``LeanExecutor``) re-implements rclpy's executor walk over
its private members, as one rclpy release has them. It runs only when the installed
rclpy is a version it mirrors (``MIRRORED_RCLPY``, read from ``importlib.metadata``);
any other version gets rclpy's ``SingleThreadedExecutor``, with a warning naming the
version, so that a new rclpy costs speed rather than correctness.

``SUBDIVE_EXECUTOR=stock`` in a node's environment runs rclpy's ``SingleThreadedExecutor``
whatever the version (``lean``, the default, runs the lean one where it can): the
switch to rule the lean executor out. It is an environment variable, not a parameter,
because the executor exists before any node that could read a parameter.
"""

import importlib.metadata
import os

from rclpy.executors import SingleThreadedExecutor
import rclpy.logging

from .service_desk import ServiceDeskExecutor

MIRRORED_RCLPY = frozenset({'7.1.5'})
"""rclpy versions whose executor internals ``LeanExecutor`` and ``ServiceDesk`` mirror."""
SWITCH = 'SUBDIVE_EXECUTOR'
"""The environment variable that picks the executor: ``lean`` (default) or ``stock``."""
CHOICES = ('lean', 'stock')


def rclpy_version():
    """Return the installed rclpy's version (its package metadata), or ``'unknown'``."""
    try:
        return importlib.metadata.version('rclpy')
    except importlib.metadata.PackageNotFoundError:
        return 'unknown'


def executor_choice(environ=None, version=None):
    """
    Return ``(executor class, warning or None, note)``: the executor to run, and why.

    ``environ`` defaults to ``os.environ``, ``version`` to ``rclpy_version()``. The
    warning names an rclpy version that forced the stock executor; the note says which
    executor runs, for the log.

    :raise ValueError: if ``SUBDIVE_EXECUTOR`` is neither ``lean`` nor ``stock``.
    """
    wanted = (os.environ if environ is None else environ).get(SWITCH, '') or 'lean'
    if wanted not in CHOICES:
        raise ValueError(f'{SWITCH} must be one of {", ".join(CHOICES)}, not {wanted!r}')
    if wanted == 'stock':
        return SingleThreadedExecutor, None, f"rclpy's SingleThreadedExecutor ({SWITCH}=stock)"
    version = rclpy_version() if version is None else version
    if version not in MIRRORED_RCLPY:
        return SingleThreadedExecutor, (
            f'rclpy {version} is not a version the lean executor mirrors '
            f'({", ".join(sorted(MIRRORED_RCLPY))}): running rclpy\'s SingleThreadedExecutor'
        ), "rclpy's SingleThreadedExecutor (unsupported rclpy)"
    return ServiceDeskExecutor, None, f'the lean executor (rclpy {version})'


def make_executor(context=None):
    """Return the executor ``executor_choice`` picks, for ``context``; log the choice."""
    executor_class, warning, note = executor_choice()
    logger = rclpy.logging.get_logger('subdive_executor')
    if warning is not None:
        logger.warning(warning)
    logger.info(f'executor: {note}')
    return executor_class(context=context)
