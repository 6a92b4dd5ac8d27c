"""
Which way a safety limit may move while the vehicle runs: only towards safety.

A limit that guards the vehicle (the command bound ``u_max``, the deepest accepted depth,
the planner's margin, the timeouts after which a stale input is reported or the safe
command applies) may be tightened at run time by anyone who can call ``set_parameters``
(an operator reacting to a fault), never loosened: loosening one takes a restart with a
new parameter file, i.e. access to the vehicle's computer rather than to its DDS domain.
Each limit says which way is safer; ``loosening`` returns the reason to refuse a change.
"""

import math

LOWER = 'lower'
"""A smaller value is safer: bounds (``u_max``, ``max_operating_depth_m``), timeouts."""
HIGHER = 'higher'
"""A larger value is safer: reserves (``margin``)."""
DIRECTIONS = (LOWER, HIGHER)


def loosening(name, current, proposed, safer):
    """
    Return why changing limit ``name`` from ``current`` to ``proposed`` is refused, or ``None``.

    ``safer`` is ``LOWER`` or ``HIGHER``. A change in the safer direction (or none) is
    accepted; one the other way, or to a value that is not a finite number, is refused.
    """
    if safer not in DIRECTIONS:
        raise ValueError(f'safer must be one of {", ".join(DIRECTIONS)}, not {safer!r}')
    if isinstance(proposed, bool) or not isinstance(proposed, (int, float)) or not (
            math.isfinite(proposed)):
        return f'{proposed!r} is not a finite number'
    looser = proposed > current if safer == LOWER else proposed < current
    if looser:
        verb = 'lowered' if safer == LOWER else 'raised'
        return (f'a safety limit: it may only be {verb} at run time (tightened), '
                f'{proposed!r} would loosen {current!r}; restart the node with a new '
                'parameter file to loosen it')
    return None
