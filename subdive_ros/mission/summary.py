"""
What a mission did, read back from its bag (``bag.read_bag``): ``MissionSummary``.

The lost-message check compares, as multisets of raw CDR bytes, what the runner received
over DDS from the plan on with what the bag holds.
"""

from collections import Counter
from dataclasses import asdict, dataclass, field
import math
import time

from .witness import STREAM_TOPICS
from ..bag import read_bag
from ..core.plan import METHODS


@dataclass
class MissionSummary:
    """
    What one mission did, read back from the bag (times in simulated seconds).

    ``surfacing_time_s`` is counted from the plan start until ``|depth| < 0.1 m`` for
    good; ``final_*`` is the last state sample, at or after ``plan start + t_f + settle``;
    ``max_abs_u`` is over every recorded ``u_ref``. ``bag_counts``: messages per topic in
    the bag; ``received_counts``: what the runner received over DDS;
    ``lost_messages``: messages the runner received from the plan on that the bag lacks
    (0 everywhere: nothing lost). ``achieved_real_time_factor``: simulated over wall
    seconds during the maneuver.
    """

    depth_m: float
    method: str
    t_f_s: float
    k_per_s: float
    plan_start_s: float
    surfacing_time_s: float
    final_depth_m: float
    final_velocity_mps: float
    final_acceleration_mps2: float
    max_abs_u: float
    max_abs_u_received: float
    u_max: float
    real_time_factor: float
    achieved_real_time_factor: float
    wall_time_s: float
    startup_wall_s: float
    maneuver_wall_s: float
    bag_counts: dict
    received_counts: dict
    lost_messages: dict
    clock: str = 'simulated'
    """'simulated' (the plant drives ``/clock``) or 'wall' (real time, as on a vehicle)."""
    bag_path: str = ''
    plot_path: str = ''
    node_pids: dict = field(default_factory=dict)
    plan_fields: dict = field(default_factory=dict, repr=False)
    received: dict = field(default_factory=dict, repr=False)

    def to_dict(self):
        """Return the JSON-ready summary (without the raw messages)."""
        data = asdict(self)
        data.pop('received')
        return _json_safe(data)

    def report(self):
        """Return the human-readable summary."""
        counts = ', '.join(f'{t} {n}' for t, n in self.bag_counts.items())
        lost = sum(self.lost_messages.values())
        return '\n'.join([
            f'mission from {self.depth_m:g} m: method {self.method}, t_f = {self.t_f_s:.3f} s'
            + ('' if math.isnan(self.k_per_s) else f', k = {self.k_per_s:.6g} 1/s'),
            f'surfaced (|depth| < 0.1 m) after {self.surfacing_time_s:.2f} s',
            f'final depth {self.final_depth_m:+.3e} m, velocity {self.final_velocity_mps:+.3e}'
            f' m/s, acceleration {self.final_acceleration_mps2:+.3e} m/s^2',
            f'max |u_ref| {self.max_abs_u:.6e} m/s^3 (u_max {self.u_max:.6e})',
            f'wall time {self.wall_time_s:.2f} s (start-up {self.startup_wall_s:.2f} s, '
            f'maneuver {self.maneuver_wall_s:.2f} s), {self.clock} clock, real-time factor '
            f'{self.real_time_factor:g} (achieved {self.achieved_real_time_factor:.1f})',
            f'bag {self.bag_path or "(temporary)"}: {counts}; lost messages: {lost}'])


def _json_safe(value):
    """Replace non-finite floats (NaN: not reached, no such field) by ``None``, recursively."""
    if isinstance(value, dict):
        return {key: _json_safe(item) for key, item in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _missing(received, recorded):
    """
    Return how many of ``received`` the bag lacks, counted as multisets of raw messages.

    Not by aligning the two in order: the runner may itself drop a message under load,
    and an alignment would then count every message before that gap as lost.
    """
    remaining = Counter(recorded)
    missing = 0
    for raw in received:
        if remaining[raw] > 0:
            remaining[raw] -= 1
        else:
            missing += 1
    return missing


def _duration_s(fields):
    """Return the plan's duration [s] (``interfaces`` imports rclpy: only when flying)."""
    from ..nodes.interfaces import plan_duration_s
    return plan_duration_s(fields)


def summarize(outcome, bag_path, depth_m, real_time_factor, wall_start, namespace=''):
    """
    Build the ``MissionSummary`` from the runner's view and the bag read back.

    Its wall time runs from ``wall_start`` to here, the bag read back included.
    ``namespace``: the vehicle's, in a fleet's bag (see ``read_bag``).
    """
    import numpy as np

    from ..studies.simulation import reach_time_s
    runner, fields, start_ns = outcome['runner'], outcome['fields'], outcome['start_ns']
    bag = read_bag(bag_path, decode=('/state', '/u_ref'), namespace=namespace)

    def topic_of(name):
        return name if name.startswith('/') else f'/{name}'

    lost = {name: _missing(runner.raw[name][runner.ready_index[name]:],
                           [raw for _, raw, _ in bag.get(topic_of(name), [])])
            for name in STREAM_TOPICS + ('plan',)}
    times, states = state_series(bag)
    window = times >= start_ns * 1e-9
    last = np.flatnonzero(times <= outcome['end_ns'] * 1e-9 + 1e-9)[-1]
    u_values = [m.data for _, _, m in bag.get('/u_ref', [])]
    from rclpy.serialization import deserialize_message
    received_u = [deserialize_message(raw, runner.types['u_ref']).data
                  for raw in runner.raw.get('u_ref', [])]
    return MissionSummary(
        depth_m=float(depth_m), method=METHODS[int(fields['method'])], t_f_s=_duration_s(fields),
        k_per_s=fields.get('k', math.nan), plan_start_s=start_ns * 1e-9,
        surfacing_time_s=reach_time_s(times[window] - start_ns * 1e-9, states[0, window]),
        final_depth_m=float(states[0, last]), final_velocity_mps=float(states[1, last]),
        final_acceleration_mps2=float(states[2, last]),
        max_abs_u=float(np.max(np.abs(u_values))) if u_values else math.nan,
        max_abs_u_received=float(np.max(np.abs(received_u))) if received_u else math.nan,
        u_max=fields.get('u_limit', math.nan), real_time_factor=float(real_time_factor),
        achieved_real_time_factor=(outcome['end_ns'] - start_ns) * 1e-9 / max(
            outcome['maneuver_wall_s'], 1e-9),
        wall_time_s=time.monotonic() - wall_start, startup_wall_s=outcome['startup_wall_s'],
        maneuver_wall_s=outcome['maneuver_wall_s'], bag_counts={t: len(m) for t, m in bag.items()},
        received_counts={topic_of(t): len(m) for t, m in runner.raw.items()},
        lost_messages={topic_of(t): n for t, n in lost.items()}, plan_fields=dict(fields),
        received={t: list(m) for t, m in runner.raw.items()})


def state_series(bag):
    """Return state times ``(n,)`` [s, simulated] and states ``(4, n)`` (with u) from a bag."""
    import numpy as np
    samples = [(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, *m.points[0].positions,
                *m.points[0].velocities, *m.points[0].accelerations, *m.points[0].effort)
               for _, _, m in bag.get('/state', [])]
    array = np.array(samples, dtype=float).reshape(-1, 5).T
    return array[0], array[1:]
