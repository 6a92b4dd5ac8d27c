"""
Offline simulation of a planned maneuver (feedforward) and of the linear baseline.

Times are ``(n,)`` [s]; signals ``(n_signals, n)``, e.g. states ``(3, n)`` = depth [m,
positive down], velocity [m/s], acceleration [m/s^2]; the command ``u`` is ``(n,)`` [m/s^3].
A reference is flown open loop with a continuous input (``control_period_s=None``:
``DepthModel.integrate``, adaptive DOP853, the independent check of the planner's algebra)
or by a sampled controller at period ``T``: the command held over each period, the plant
advanced by the exact zero-order-hold matrices, vectorized over all steps. ``hold='mean'``
holds the exact mean of ``u_ref`` over the period (``plan.held_command``), ``'sample'``
holds ``u_ref(t_k)`` (half a period late on average). "Reached" (``reach_time_s``): the
first time after which ``|depth - target|`` stays below a tolerance (default 0.1 m).
"""

from dataclasses import dataclass, replace

import numpy as np

DEFAULT_TOLERANCE_M = 0.1
"""Depth band around the target inside which the vehicle counts as arrived [m]."""
DEFAULT_OUTPUT_PERIOD_S = 1.0
"""Spacing of the output samples of continuous-time simulations [s]."""
HOLDS = ('mean', 'sample')


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """
    One simulated maneuver (array convention in the module docstring).

    ``u[k]`` is the command applied from ``times_s[k]`` (held until ``times_s[k + 1]`` by a
    sampled controller). ``reference_states``/``reference_u`` are ``None`` without a
    reference. ``final_error`` ``(3,)`` is the state at the end minus the target state
    (depth [m], velocity [m/s], acceleration [m/s^2]). ``max_abs_u`` [m/s^3] is over all
    commands; ``u_max`` [m/s^3] is the model's bound; ``surfacing_time_s`` is the
    ``reach_time_s`` of the run (NaN if never reached within the horizon).
    """

    times_s: np.ndarray
    states: np.ndarray
    u: np.ndarray
    reference_states: np.ndarray
    reference_u: np.ndarray
    final_error: np.ndarray
    max_abs_u: float
    u_max: float
    surfacing_time_s: float
    label: str = ''

    def decimated(self, step):
        """Return a copy keeping every ``step``-th sample and the last one (for plots)."""
        keep = np.unique(np.append(np.arange(0, self.times_s.size, step), self.times_s.size - 1))

        def thin(signal):
            return None if signal is None else signal[..., keep]

        return replace(self, times_s=self.times_s[keep], states=self.states[:, keep],
                       u=self.u[keep], reference_states=thin(self.reference_states),
                       reference_u=thin(self.reference_u))


def reach_time_s(times_s, depth_m, target_depth_m=0.0, tolerance_m=DEFAULT_TOLERANCE_M):
    """
    Return the first time after which ``|depth - target| < tolerance_m`` for good [s].

    "For good" means until the last sample. The crossing is interpolated linearly between
    the last sample outside the band and the next one. Returns NaN when the last sample
    is still outside the band (not reached within the horizon).
    """
    distance = np.abs(np.asarray(depth_m, dtype=float) - target_depth_m)
    outside = np.flatnonzero(distance >= tolerance_m)
    if outside.size == 0:
        return float(times_s[0])
    last = outside[-1]
    if last == distance.size - 1:
        return float('nan')
    fraction = (distance[last] - tolerance_m) / (distance[last] - distance[last + 1])
    return float(times_s[last] + fraction * (times_s[last + 1] - times_s[last]))


def zoh_response(model, period_s, initial_state, u):
    """
    Return the states ``(3, n + 1)`` of the exact ZOH recurrence for held commands ``u`` ``(n,)``.

    ``x[k+1] = Phi x[k] + Gamma u[k]`` with ``model.zoh_matrices(period_s)``. The chain
    structure of the model (``Phi`` upper triangular with unit depth and velocity
    diagonal) splits the recurrence into one first-order filter for the acceleration
    (``lfilter``) and two running sums, so that it is vectorized over all steps.
    """
    transition = model.zoh_matrices(period_s)
    phi, gamma = transition[:, :3], transition[:, 3]
    x1, x2, x3 = np.asarray(initial_state, dtype=float)
    u = np.asarray(u, dtype=float)
    b, a = [gamma[2]], [1.0, -phi[2, 2]]
    from scipy.signal import lfilter, lfiltic  # here: the mission summary imports this module
    acceleration = np.concatenate(([x3], lfilter(b, a, u, zi=lfiltic(b, a, [x3]))[0]))
    velocity = x2 + np.concatenate(([0.0], np.cumsum(phi[1, 2] * acceleration[:-1]
                                                     + gamma[1] * u)))
    depth = x1 + np.concatenate(([0.0], np.cumsum(phi[0, 1] * velocity[:-1]
                                                  + phi[0, 2] * acceleration[:-1]
                                                  + gamma[0] * u)))
    return np.array([depth, velocity, acceleration])


def sampled_feedforward(trajectory, period_s, hold='mean'):
    """
    Return sample times ``(n + 1,)``, reference states ``(3, n + 1)``, commands ``(n,)``.

    ``n = ceil(duration / period_s)`` periods cover the maneuver (``u_ref = 0`` after it).
    ``hold='mean'``: the exact mean of ``u_ref`` over each period, computed for all periods
    at once from ``u = x3' + a x3``: ``(x3(t_k+T) - x3(t_k) + a (x2(t_k+T) - x2(t_k))) / T``
    with the planner's ``a`` (the same number as ``plan.held_command``). ``hold='sample'``:
    ``u_ref(t_k)``.
    """
    if hold not in HOLDS:
        raise ValueError(f'unknown hold {hold!r}; choose one of {", ".join(HOLDS)}')
    if not period_s > 0.0:
        raise ValueError(f'control period must be > 0 s, got {period_s!r}')
    n_periods = max(int(np.ceil(trajectory.duration_s / period_s - 1e-9)), 1)
    times = period_s * np.arange(n_periods + 1)
    reference = trajectory.states(times)
    if hold == 'mean':
        damping = trajectory.model.damping_per_s
        u = (np.diff(reference[2]) + damping * np.diff(reference[1])) / period_s
    else:
        u = trajectory.u(times[:-1])
    return times, reference, u


def simulate_feedforward(trajectory, model=None, control_period_s=None, hold='mean',
                         initial_state=None, output_period_s=DEFAULT_OUTPUT_PERIOD_S,
                         tolerance_m=DEFAULT_TOLERANCE_M, label=''):
    """
    Fly ``trajectory`` open loop on ``model`` (default: its own); return a ``SimulationResult``.

    ``control_period_s=None``: continuous input, integrated, output every
    ``output_period_s`` (and at the end). Otherwise a sampled controller with the given
    ``hold`` (see ``sampled_feedforward``), output at the sample times; the last command
    entry is 0 (the maneuver is over). ``initial_state`` ``(3,)`` defaults to the
    reference start. The horizon ends with the maneuver (rounded up to a period).
    """
    model = trajectory.model if model is None else model
    start = trajectory.states(0.0) if initial_state is None else initial_state
    start = np.asarray(start, dtype=float)
    if control_period_s is None:
        n_out = max(int(np.ceil(trajectory.duration_s / output_period_s - 1e-9)), 1)
        times = np.linspace(0.0, trajectory.duration_s, n_out + 1)
        states = model.integrate(trajectory.u, start, times)
        reference = trajectory.states(times)
        u = trajectory.u(times)
    else:
        times, reference, held = sampled_feedforward(trajectory, control_period_s, hold)
        states = zoh_response(model, control_period_s, start, held)
        u = np.append(held, 0.0)
    return SimulationResult(
        times, states, u, reference, trajectory.u(times), states[:, -1] - reference[:, -1],
        float(np.max(np.abs(u))), model.u_max,
        reach_time_s(times, states[0], reference[0, -1], tolerance_m), label)


def simulate_linear_baseline(baseline, start_depth_m=100.0, target_depth_m=0.0,
                             duration_s=4000.0, control_period_s=None,
                             output_period_s=DEFAULT_OUTPUT_PERIOD_S,
                             tolerance_m=DEFAULT_TOLERANCE_M, label='linear baseline'):
    """
    Simulate state feedback ``baseline`` from rest at ``start_depth_m`` for ``duration_s``.

    ``baseline`` has ``model`` and ``command(states, target_depth_m)`` (see
    ``linear_baseline.LinearBaseline``). ``control_period_s=None``: continuous feedback
    (DOP853, output every ``output_period_s``); otherwise the command is computed at each
    sample and held over the period (exact ZOH steps). No reference: the target is the
    state ``(target_depth_m, 0, 0)``.
    """
    model = baseline.model
    start = np.array([start_depth_m, 0.0, 0.0])
    if control_period_s is None:
        times, states = _continuous_feedback(baseline, start, target_depth_m, duration_s,
                                             output_period_s)
    else:
        times, states = _sampled_feedback(baseline, start, target_depth_m, duration_s,
                                          control_period_s)
    u = baseline.command(states, target_depth_m)
    final_error = states[:, -1] - np.array([target_depth_m, 0.0, 0.0])
    return SimulationResult(times, states, u, None, None, final_error,
                            float(np.max(np.abs(u))), model.u_max,
                            reach_time_s(times, states[0], target_depth_m, tolerance_m), label)


def _continuous_feedback(baseline, start, target_depth_m, duration_s, output_period_s):
    """Integrate the closed loop; return output times ``(n,)`` and states ``(3, n)``."""
    model = baseline.model
    n_out = max(int(np.ceil(duration_s / output_period_s - 1e-9)), 1)
    times = np.linspace(0.0, duration_s, n_out + 1)
    from scipy.integrate import solve_ivp
    solution = solve_ivp(
        lambda t, x: model.derivative(x, baseline.command(x, target_depth_m)),
        (0.0, duration_s), start, method='DOP853', t_eval=times, rtol=1e-10, atol=1e-12)
    if not solution.success:
        raise RuntimeError(f'integration failed: {solution.message}')
    return times, solution.y


def _sampled_feedback(baseline, start, target_depth_m, duration_s, period_s):
    """Step the sampled closed loop exactly; return sample times ``(n,)`` and states ``(3, n)``."""
    transition = baseline.model.zoh_matrices(period_s)
    phi, gamma = transition[:, :3], transition[:, 3]
    n_periods = max(int(np.ceil(duration_s / period_s - 1e-9)), 1)
    states = np.empty((3, n_periods + 1))
    states[:, 0] = start
    for k in range(n_periods):
        states[:, k + 1] = phi @ states[:, k] + gamma * baseline.command(states[:, k],
                                                                         target_depth_m)
    return period_s * np.arange(n_periods + 1), states
