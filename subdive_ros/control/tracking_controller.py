"""
The feedback mode: feedforward ``u_ref`` plus state feedback on the estimated tracking error.

At each control tick ``t_k`` the controller propagates its Kalman filter
(``state_estimator``) over the last period with the command it applied, corrects it with
the depth reading, and commands ``u = clip(u_ff + K (x_ref - x_hat) - b_hat)``
(``feedback_law``), ``u_ff`` the exact mean of ``u_ref`` over the coming period. After
``t_f`` the reference is the target at rest and ``u_ff = 0``: the feedback holds it.

The gain ``K`` (``lqr_gain``) is a discrete LQR on the exact ZOH model, weighted by
Bryson's rule; it starts soft while the filter is young (``GainSchedule``). The planner
leaves ``margin`` of the limit to the feedback: plan with
``ManeuverRequest(u_limit=planning_limit(model, margin))``. ``feedback=False``
(``TrackingController.feedforward``) is the paper's mode: ``K = 0``, no estimator, the
clipped ``u_ff`` alone.
"""

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

from .state_estimator import DepthKalmanFilter, discretize, FilterNoise, N_STATES
from ..core.model import DepthModel
from ..core.plan import held_command

DEFAULT_MARGIN = 0.55
"""Share of ``u_max`` the planner leaves to the feedback (plans use ``0.45 u_max``)."""
DEFAULT_FEEDBACK_SHARE = 0.2
"""Share of ``u_max`` the LQR weighting expects the tracking feedback to use."""
DEFAULT_TOLERATED_ERRORS = (0.1, 1.0e-2, 1.0e-3)
"""Bryson weights of the LQR: depth [m], velocity [m/s], acceleration [m/s^2] errors."""
SOFT_START_S = (200.0, 400.0)
"""Filter ages [s]: the soft gain until the first, blended into the full gain by the second."""
SOFT_START_FACTOR = 3.0
"""The soft gain is the LQR of this many times the tolerated errors."""


def planning_limit(model, margin=DEFAULT_MARGIN):
    """Return the ``|u_ref|`` bound for the planner, ``(1 - margin) u_max`` [m/s^3]."""
    if not 0.0 <= margin < 1.0:
        raise ValueError(f'margin must be in [0, 1), got {margin!r}')
    return (1.0 - margin) * model.u_max


def lqr_gain(model=DepthModel(), period_s=0.1, tolerated_errors=DEFAULT_TOLERATED_ERRORS,
             feedback_u_mps3=None):
    """
    Return the discrete LQR gain ``K`` ``(3,)`` [m/s^3 per m, per m/s, per m/s^2].

    Minimizes ``sum (e_i / tolerated_i)^2 + (u_fb / feedback_u)^2`` on the exact ZOH model
    at ``period_s``; ``feedback_u_mps3`` defaults to ``DEFAULT_FEEDBACK_SHARE * u_max``.
    The Riccati equation is solved in coordinates scaled by those weights (the raw numbers
    span 10 orders of magnitude).

    The default weights (0.1 m, 1 cm/s, 1 mm/s^2 of tolerated error against 20 % of
    ``u_max``) put the regulator's poles several times faster than ``a``, so a +-20 % error
    in ``a`` keeps the loop, filter included, stable (``closed_loop_matrix``), and slow
    enough that 0.05 m of gauge noise, through the filter, costs a small share of ``u_max``
    in command noise.
    """
    if feedback_u_mps3 is None:
        feedback_u_mps3 = DEFAULT_FEEDBACK_SHARE * model.u_max
    scale = np.asarray(tolerated_errors, dtype=float)
    transition = model.zoh_matrices(period_s)
    phi = transition[:, :3] * scale[np.newaxis, :] / scale[:, np.newaxis]
    gamma = (transition[:, 3] * feedback_u_mps3 / scale)[:, np.newaxis]
    riccati = solve_discrete_are(phi, gamma, np.eye(3), np.eye(1))
    scaled_gain = np.linalg.solve(gamma.T @ riccati @ gamma + np.eye(1),
                                  gamma.T @ riccati @ phi)[0]
    return feedback_u_mps3 * scaled_gain / scale


@dataclass(frozen=True, eq=False)
class GainSchedule:
    """
    The LQR gain over the filter's age [s]: ``soft`` until ``soft_until_s``, then ``full``.

    Between ``soft_until_s`` and ``full_from_s`` the gain blends linearly, so the command
    has no step. ``constant(gain)`` is one gain at every age.

    Why a soft start: the filter starts with no knowledge of the water's disturbance and
    needs about 40 s of readings to see one of a tenth of ``u_max`` through 0.05 m of gauge
    noise. Meanwhile the vehicle falls off the plan, and a full-gain correction of that
    lag, on top of a plan at its peak, would hold the command at ``u_max`` for tens of
    seconds. So for ``SOFT_START_S[0]`` the gain is the LQR of ``SOFT_START_FACTOR`` times
    the tolerated errors, blending into the full gain by ``SOFT_START_S[1]``: the lag is
    taken back slowly while the vehicle is deep, and the full gain holds the approach and
    the target. With the planner's ``DEFAULT_MARGIN`` the robustness campaign keeps every
    run below 1 % of its samples at the clip (``docs/studies.md``).
    """

    soft: np.ndarray
    full: np.ndarray
    soft_until_s: float = SOFT_START_S[0]
    full_from_s: float = SOFT_START_S[1]

    def __post_init__(self):
        """Refuse gains that are not three finite numbers, or ages out of order."""
        for name in ('soft', 'full'):
            gain = np.asarray(getattr(self, name), dtype=float)
            if gain.shape != (3,) or not np.all(np.isfinite(gain)):
                raise ValueError(f'{name} gain must be 3 finite numbers, got {gain!r}')
            object.__setattr__(self, name, gain)
        if not 0.0 <= self.soft_until_s <= self.full_from_s:
            raise ValueError('the soft start needs 0 <= soft_until_s <= full_from_s, got '
                             f'{self.soft_until_s!r}, {self.full_from_s!r}')

    @classmethod
    def constant(cls, gain):
        """Return the schedule of one gain ``(3,)`` at every age."""
        return cls(gain, gain, 0.0, 0.0)

    def gain(self, age_s):
        """Return ``K`` ``(3,)`` for a filter ``age_s`` old (the full gain past the blend)."""
        if age_s >= self.full_from_s:
            return self.full
        if age_s <= self.soft_until_s:
            return self.soft
        span = self.full_from_s - self.soft_until_s
        return self.soft + ((age_s - self.soft_until_s) / span) * (self.full - self.soft)


def gain_schedule(model=DepthModel(), period_s=0.1, tolerated_errors=DEFAULT_TOLERATED_ERRORS):
    """Return the controller's ``GainSchedule``: the soft start into ``lqr_gain``."""
    soft = lqr_gain(model, period_s, SOFT_START_FACTOR * np.asarray(tolerated_errors, float))
    return GainSchedule(soft, lqr_gain(model, period_s, tolerated_errors))


def as_schedule(gain, model, period_s):
    """Return ``gain`` as a ``GainSchedule``: ``None`` is ``gain_schedule``, ``(3,)`` constant."""
    if gain is None:
        return gain_schedule(model, period_s)
    return gain if isinstance(gain, GainSchedule) else GainSchedule.constant(gain)


def feedback_law(u_ff, reference_state, state_estimate, bias_estimate, gain, u_max):
    """
    Return ``clip(u_ff + K (x_ref - x_hat) - b_hat, -u_max, u_max)`` [m/s^3].

    Works on one run (states ``(3,)``) or runs in lockstep (``(3, n)``, others ``(n,)``),
    element by element: a run's command does not depend on the others (no BLAS call whose
    rounding changes with ``n``). Where the sum is not finite the clipped ``u_ff`` (or 0) is
    used instead. The batch engine calls it once a tick for thousands of runs: the fallback
    is only computed when it is needed, and ``minimum(maximum())`` is ``clip`` (the same
    values) without its wrapper's cost.
    """
    error = np.asarray(reference_state, dtype=float) - state_estimate
    with np.errstate(invalid='ignore', over='ignore'):
        feedback = gain[0] * error[0] + gain[1] * error[1] + gain[2] * error[2]
        u = u_ff + feedback - bias_estimate
    finite = np.isfinite(u)
    if not finite.all():
        u = np.where(finite, u, np.where(np.isfinite(u_ff), u_ff, 0.0))
    return np.minimum(np.maximum(u, -u_max), u_max)


def closed_loop_matrix(model, plant_model, gain, filter_gain, period_s):
    """
    Return the ``(7, 7)`` matrix of the sampled loop (regulation, no clip) on ``plant_model``.

    State ``(x (3), z_hat (4))``: the true plant (its own ``a``) and the filter's updated
    estimate (the planner's ``a``, steady gain ``filter_gain`` ``(4,)``), with
    ``u = -K x_hat - b_hat``. Its spectral radius below 1 means the loop is stable for
    that mismatch.
    """
    plant = plant_model.zoh_matrices(period_s)
    phi, gamma = plant[:, :3], plant[:, 3]
    transition, input_vector, _ = discretize(model, FilterNoise(), period_s)
    law = -np.append(gain, 1.0)
    correction = np.eye(N_STATES) - np.outer(filter_gain, np.eye(N_STATES)[0])
    top = np.hstack([phi, np.outer(gamma, law)])
    estimate_from_plant = np.outer(filter_gain, np.eye(3)[0]) @ phi
    estimate = (correction @ (transition + np.outer(input_vector, law))
                + np.outer(filter_gain, gamma[0] * law))
    return np.vstack([top, np.hstack([estimate_from_plant, estimate])])


@dataclass(frozen=True)
class ControlStep:
    """
    What the controller did at one tick.

    ``u`` the command [m/s^3] to hold until the next tick; ``u_ff`` its feedforward part;
    ``estimate`` ``(x1, x2, x3, b)`` after the reading (``None`` in feedforward mode);
    ``accepted`` whether the depth reading was used; ``staleness_s`` seconds since the last
    accepted reading (0 at the start, which is known); ``saturated`` whether the clip acted.
    """

    time_s: float
    u: float
    u_ff: float
    estimate: np.ndarray
    accepted: bool
    staleness_s: float
    saturated: bool


class TrackingController:
    """
    Fly a trajectory (``plan.Plan.trajectory``) at a sampled period, with or without feedback.

    ``gain`` is a ``GainSchedule``, a gain ``(3,)`` for every age, or ``None`` (the soft
    start, ``gain_schedule``), timed from the first tick, where the filter starts. Call
    ``command(t_since_start_s, depth_measurement_m)`` once per tick, in increasing time; it
    returns the command to hold until the next tick and stores a ``ControlStep`` in
    ``last``. A missing reading (``None``, NaN, inf) means: predict only, report the
    staleness. ``switch_trajectory`` replans in flight, keeping the estimate (and its age).
    The clip is the last operation and a non-finite value falls back to the clipped
    feedforward, so the command never exceeds ``u_max`` and is never NaN.
    """

    def __init__(self, trajectory, period_s=0.1, gain=None, noise=FilterNoise(),
                 feedback=True, start_state=None):
        self.model = trajectory.model
        self.period_s = float(period_s)
        self.trajectory = trajectory
        self.feedback = bool(feedback)
        self.gains = as_schedule(np.zeros(3) if not feedback else gain, self.model,
                                 self.period_s)
        start = trajectory.states(0.0) if start_state is None else start_state
        self.estimator = (DepthKalmanFilter(self.model, self.period_s, start, noise)
                          if feedback else None)
        self._offset_s = 0.0
        self._first_time_s = None  # the filter's start: its age sets the gain
        self._last_time_s = None
        self._last_u = 0.0
        self._last_reading_s = 0.0
        self.last = None

    @classmethod
    def feedforward(cls, trajectory, period_s=0.1):
        """Return the paper's controller: the held feedforward alone (``K = 0``, no filter)."""
        return cls(trajectory, period_s, feedback=False)

    def switch_trajectory(self, trajectory, t_since_start_s):
        """Fly ``trajectory`` from ``t_since_start_s`` on (its time 0), keeping the estimate."""
        self.trajectory = trajectory
        self._offset_s = float(t_since_start_s)

    def command(self, t_since_start_s, depth_measurement_m=None):
        """Return the command [m/s^3] for the tick at ``t_since_start_s`` (see the class)."""
        time_s = float(t_since_start_s)
        if not np.isfinite(time_s) or (self._last_time_s is not None
                                       and time_s <= self._last_time_s):
            raise ValueError(f'tick time must be finite and increasing, got {time_s!r}')
        local_s = time_s - self._offset_s
        u_ff = held_command(self.trajectory, local_s, self.period_s)
        accepted, estimate = False, None
        reference, state, bias = np.zeros(3), np.zeros(3), 0.0
        if self.feedback:
            if self._last_time_s is not None:
                self.estimator.predict(self._last_u, time_s - self._last_time_s)
            reading = np.nan if depth_measurement_m is None else depth_measurement_m
            accepted = self.estimator.update(float(reading))
            estimate = self.estimator.estimate
            reference, state, bias = self.trajectory.states(local_s), estimate[:3], estimate[3]
        if self._first_time_s is None:
            self._first_time_s = time_s
        gain = self.gains.gain(time_s - self._first_time_s)
        u = float(feedback_law(u_ff, reference, state, bias, gain, self.model.u_max))
        if accepted or self._last_time_s is None:
            self._last_reading_s = time_s
        self._last_time_s, self._last_u = time_s, u
        self.last = ControlStep(time_s, u, float(u_ff), estimate, accepted,
                                time_s - self._last_reading_s,
                                abs(u) >= self.model.u_max)
        return u
