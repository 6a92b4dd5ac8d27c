"""
Argument types shared by the ``subdive`` subcommands: each refuses a bad value with a reason.

An ``argparse`` ``type`` raises ``ArgumentTypeError``; ``OneLineParser`` turns that into one
line on stderr and exit code 2, never a traceback.
"""

import argparse
import math
import re

from ..core.model import DEEPEST_OCEAN_M


NEGATIVE_NUMBER = re.compile(r'^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$')
"""What a negative number looks like, scientific notation included (``-2.1e-03``)."""


class OneLineParser(argparse.ArgumentParser):
    """
    An argument parser whose errors are one line and exit code 2.

    It also takes ``-2.1e-03`` as a value: argparse's own ``_negative_number_matcher``
    knows only ``-2`` and ``-2.1``, and treats anything else after a dash as an option.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message):
        """Print ``prog: error: message`` alone and exit with status 2."""
        self.exit(2, f'{self.prog}: error: {message}\n')


def _number(text):
    """Parse a finite float, or say why not."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f'{text!r} is not a finite number')
    return value


def depth_arg(text):
    """Parse a depth [m]: finite, > 0, and no deeper than the deepest ocean."""
    value = _number(text)
    if not 0.0 < value <= DEEPEST_OCEAN_M:
        raise argparse.ArgumentTypeError(f'depth {value:g} m is not in '
                                         f'(0, {DEEPEST_OCEAN_M:g}]')
    return value


def target_depth_arg(text):
    """Parse a target depth [m]: like ``depth_m`` but the surface (0) is allowed."""
    value = _number(text)
    if not 0.0 <= value <= DEEPEST_OCEAN_M:
        raise argparse.ArgumentTypeError(f'target depth {value:g} m is not in '
                                         f'[0, {DEEPEST_OCEAN_M:g}]')
    return value


def finite_arg(text):
    """Parse any finite number."""
    return _number(text)


def fraction_arg(text):
    """Parse a fraction in [0, 1)."""
    value = _number(text)
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f'{value:g} is not in [0, 1)')
    return value


def positive_arg(text):
    """Parse a finite number > 0."""
    value = _number(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f'{value:g} is not > 0')
    return value


def rate_hz_arg(text):
    """Parse a controller rate [Hz] in [0, 1000] (0: continuous)."""
    value = _number(text)
    if value < 0.0 or value > 1000.0:
        raise argparse.ArgumentTypeError(f'rate {value:g} Hz is not in [0, 1000]')
    return value


def non_negative_arg(text):
    """Parse a finite number >= 0."""
    value = _number(text)
    if value < 0.0:
        raise argparse.ArgumentTypeError(f'{value:g} is not >= 0')
    return value


def run_count_arg(text):
    """Parse a number of runs in [1, 1000000]."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a whole number') from None
    if not 1 <= value <= 1_000_000:
        raise argparse.ArgumentTypeError(f'{value} runs is not in [1, 1000000]')
    return value


def worker_count_arg(text):
    """Parse a number of Dask worker processes in [1, 256]."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a whole number') from None
    if not 1 <= value <= 256:
        raise argparse.ArgumentTypeError(f'{value} workers is not in [1, 256]')
    return value


def run_index_arg(text):
    """Parse a run index (0-based, as in a ``--out`` file)."""
    if not text.isdigit():
        raise argparse.ArgumentTypeError(f'run {text!r} is not a whole number >= 0')
    return int(text)


def real_time_factor_arg(text):
    """Parse a real-time factor in [0, 1e5] (0: as fast as possible)."""
    value = _number(text)
    if not 0.0 <= value <= 1e5:
        raise argparse.ArgumentTypeError(f'real-time factor {value:g} is not in [0, 1e5]')
    return value


def domain_id_arg(text):
    """Parse a ROS domain id (0..232, the range Fast DDS maps to ports)."""
    if not text.isdigit() or int(text) > 232:
        raise argparse.ArgumentTypeError(f'domain id {text!r} is not an integer in 0..232')
    return int(text)
