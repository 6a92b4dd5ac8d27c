"""
Which way a safety limit may move while the vehicle runs: only towards safety.

A limit that guards the vehicle (the command bound ``u_max``, the deepest accepted depth,
the planner's margin, the timeouts after which a stale input is reported or a fallback
applies) may be tightened at run time, never loosened: loosening one takes a restart
with a new parameter file. ``loosening`` returns the reason to refuse a change.

A tighter command bound is safer only if the vehicle can still finish or stop within
it. So it never clamps the plan in force: it is taken as it is when the rest of the plan
keeps within it; otherwise through a stop within it from the reference at the next tick,
the command continuous; otherwise it is refused while the maneuver lasts, with the reason
(``plan_schedule``: ``remaining_peak``, ``stop_within``, ``PlanSchedule.limit_plan``).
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
