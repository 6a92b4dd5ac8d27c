"""
The compiled engine: ``batch_engine``'s runs flown one at a time in machine code (numba).

A run is one scalar loop over its ticks, both modes side by side on the same water, each
stopping at its own ``t_final``: no arrays across runs, no per-tick call overhead. It
flies what the reference (``loop_engine``) and ``batch_engine`` fly: the same plant steps,
references (Horner's rule in ``w``), feedback law, filter and gate, so its outcomes are
theirs to round-off (``test_batch_engine``). The water's normals come from the run's own
generator, drawn by numpy in one call a run, in the order ``disturbances.WaterPlant``
reads them. The filter's gains (``batch_engine.filter_gains``) are shared by the runs.
numba keeps the machine code on disk (``cache=True``: beside this file, or in the user's
cache where that is read-only), so a process loads it instead of compiling it (seconds).
Without numba, ``AVAILABLE`` is false and ``fly_chunk_compiled`` warns once and flies
with ``batch_engine`` instead.
"""

import math
import warnings

import numpy as np

from .batch_engine import batch_transitions, filter_gains, fly_chunk, ModeRuns
from ..control.state_estimator import discretize

try:
    import numba
except ImportError as error:
    numba, MISSING = None, f'{type(error).__name__}: {error}'
else:
    MISSING = None
AVAILABLE = numba is not None
"""Whether numba imports here (else the compiled engine is ``batch_engine``)."""


def fly_chunk_compiled(plans, start_states, plant_damping_per_s, constant_disturbance_mps3,
                       rngs, conditions, model, period_s, final_index, gains, noise,
                       history_stride=0):
    """
    ``batch_engine.fly_chunk`` in machine code: ``(open ModeRuns, closed ModeRuns, gated)``.

    The same arguments and results. Histories (``history_stride`` > 0, for plots of a few
    runs) are ``batch_engine``'s, as is every chunk when numba is missing.
    """
    args = (plans, start_states, plant_damping_per_s, constant_disturbance_mps3, rngs,
            conditions, model, period_s, final_index, gains, noise)
    if history_stride or not AVAILABLE:
        if not AVAILABLE:
            warnings.warn(f'WARN: numba does not import ({MISSING}): the compiled engine '
                          'flies with the numpy batch engine instead', RuntimeWarning)
        return fly_chunk(*args, history_stride)
    return _fly_compiled(*args)


def _fly_compiled(plans, start_states, plant_damping_per_s, constant_disturbance_mps3, rngs,
                  conditions, model, period_s, final_index, gains, noise):
    """Fly the chunk run by run with ``_fly_run``; the arrays it needs, built once a chunk."""
    runs = start_states.shape[1]
    final_index = np.asarray(final_index, dtype=np.int64)
    n_steps = int(final_index.max())
    phi, gamma = batch_transitions(plant_damping_per_s, period_s)
    plant = np.ascontiguousarray(np.concatenate([phi.reshape(9, runs), gamma]).T)
    update, variances = filter_gains(model, period_s, noise, n_steps)
    transition, input_vector, _ = discretize(model, noise, period_s)
    opened, closed = plans
    t_f = closed.t_f_s[:, np.newaxis]
    closed_polynomials = np.ascontiguousarray(np.stack(
        [closed.derivatives[:, 0], closed.derivatives[:, 1] / t_f,
         closed.derivatives[:, 2] / t_f ** 2], axis=1))
    t_f = opened.t_f_s[:, np.newaxis]
    open_polynomial = np.ascontiguousarray(
        opened.derivatives[:, 2] / t_f ** 2
        + opened.model.damping_per_s * opened.derivatives[:, 1] / t_f)
    shapes = np.ascontiguousarray(np.stack([_shape(opened), _shape(closed)], axis=1))
    rho = float(np.exp(-period_s / conditions.slow_disturbance_time_constant_s))
    noise_std = float(conditions.gauge_noise_std_m)
    slow_std = float(conditions.slow_disturbance_std_mps3)
    gate = np.inf if noise.gate_sigmas is None else float(noise.gate_sigmas)
    shared = np.array([period_s, model.damping_per_s, model.u_max, gate, noise_std, slow_std,
                       rho, slow_std * np.sqrt(1.0 - rho ** 2), *gains.soft, *gains.full,
                       gains.soft_until_s, gains.full_from_s])
    columns = int(noise_std > 0.0) + int(slow_std > 0.0)
    starts = np.ascontiguousarray(start_states.T, dtype=float)
    constant = np.ascontiguousarray(constant_disturbance_mps3, dtype=float)
    finals = np.full((runs, 2, 3), np.nan)
    extremes = np.zeros((runs, 2, 3))
    gated = np.zeros(runs, dtype=np.bool_)
    normals = np.empty(1 + columns * n_steps)
    for run in range(runs):
        ticks = final_index[:, run]
        drawn = normals[:1 + columns * int(ticks.max())]
        rngs[run].standard_normal(out=drawn)
        gated[run] = _fly_run(ticks[0], ticks[1], starts[run], plant[run], constant[run],
                              shapes[run], open_polynomial[run], closed_polynomials[run],
                              shared, drawn, transition, input_vector, update, variances,
                              finals[run], extremes[run])
    modes = tuple(ModeRuns(finals[:, m].T.copy(), extremes[:, m, 0].copy(),
                           extremes[:, m, 1].copy(), extremes[:, m, 2].copy())
                  for m in range(2))
    return modes[0], modes[1], gated


def _shape(plan):
    """Return a plan's ``(n, 4)`` ``t_f``, ``lam``, ``expm1(lam)`` (1 at 0), target depth."""
    eps = np.where(plan.lam == 0.0, 1.0, np.expm1(plan.lam))
    return np.stack([plan.t_f_s, plan.lam, eps, plan.target_depth_m], axis=1)


def _jit(function):
    """Compile ``function`` with numba (cached on disk), or leave it Python without numba."""
    if numba is None:
        return function
    return numba.njit(cache=True, nogil=True, error_model='numpy')(function)


@_jit
def _w(time_s, shape):
    """Return a plan's ``w`` at ``time_s`` (clipped to ``[0, t_f]``), as ``ProfileBatch._w``."""
    s = min(max(time_s / shape[0], 0.0), 1.0)
    if shape[1] == 0.0:
        return s
    return math.expm1(shape[1] * s) / shape[2]


@_jit
def _horner(coefficients, w):
    """Return the polynomial ``coefficients`` (power, lowest first) at ``w``."""
    value = coefficients[-1]
    for i in range(coefficients.size - 2, -1, -1):
        value = value * w + coefficients[i]
    return value


@_jit
def _closed_reference(time_s, shape, polynomials, a, out):
    """Write the closed plan's depth, velocity, acceleration at ``time_s``; return ``x3 + a x2``."""
    w = _w(time_s, shape)
    out[0] = _horner(polynomials[0], w) + shape[3]
    out[1] = _horner(polynomials[1], w)
    out[2] = _horner(polynomials[2], w)
    return out[2] + a * out[1]


@_jit
def _gain(shared, age_s, i):
    """Return entry ``i`` of ``tracking_controller.GainSchedule.gain(age_s)``."""
    soft, full = shared[8 + i], shared[11 + i]
    soft_until, full_from = shared[14], shared[15]
    if age_s >= full_from:
        return full
    if age_s <= soft_until:
        return soft
    return soft + ((age_s - soft_until) / (full_from - soft_until)) * (full - soft)


@_jit
def _plant_step(plant, state, drive):
    """Step ``state`` ``(3,)`` by the run's ZOH (``plant``: ``Phi`` row-major, ``Gamma``)."""
    x0 = plant[0] * state[0] + plant[1] * state[1] + plant[2] * state[2]
    x1 = plant[3] * state[0] + plant[4] * state[1] + plant[5] * state[2]
    x2 = plant[6] * state[0] + plant[7] * state[1] + plant[8] * state[2]
    state[0] = x0 + plant[9] * drive
    state[1] = x1 + plant[10] * drive
    state[2] = x2 + plant[11] * drive


@_jit
def _fly_run(n_open, n_closed, start, plant, constant, shapes, open_polynomial,
             closed_polynomials, shared, normals, transition, input_vector, update, variances,
             finals, extremes):
    """
    Fly one run's two modes; write ``finals`` ``(2, 3)`` and ``extremes`` ``(2, 3)``.

    ``extremes`` per mode: the shallowest depth, ``max |u|``, the samples at ``u_max``.
    Returns whether the gate would have refused a closed-loop reading before ``t_final``.
    """
    period, a, u_max, gate = shared[0], shared[1], shared[2], shared[3]
    noise_std, slow_std, rho, shock_std = shared[4], shared[5], shared[6], shared[7]
    states = np.empty((2, 3))
    for mode in range(2):
        states[mode] = start
        extremes[mode, 0] = start[0]
    estimate = np.zeros(4)
    estimate[:3] = start
    predicted = np.empty(4)
    reference = np.empty(3)
    slow = slow_std * normals[0]
    drawn = 1
    open_now = _horner(open_polynomial, _w(0.0, shapes[0]))
    closed_now = _closed_reference(0.0, shapes[1], closed_polynomials, a, reference)
    gated = False
    for k in range(max(n_open, n_closed)):
        gauge = 0.0
        if noise_std > 0.0:
            gauge = noise_std * normals[drawn]
            drawn += 1
        shock = 0.0
        if slow_std > 0.0:
            shock = normals[drawn]
            drawn += 1
        disturbance = constant + slow
        later = (k + 1) * period
        if k < n_open:
            open_next = _horner(open_polynomial, _w(later, shapes[0]))
            u = min(max((open_next - open_now) / period, -u_max), u_max)
            open_now = open_next
            _plant_step(plant, states[0], u + disturbance)
            _account(extremes[0], states[0, 0], u, u_max)
        if k < n_closed:
            innovation = states[1, 0] + gauge - estimate[0]
            if abs(innovation) > gate * math.sqrt(variances[k]):
                gated = True
            for i in range(4):
                estimate[i] += update[k, i] * innovation
            age = k * period
            r0, r1, r2 = reference[0], reference[1], reference[2]
            closed_next = _closed_reference(later, shapes[1], closed_polynomials, a, reference)
            u_ff = (closed_next - closed_now) / period
            closed_now = closed_next
            feedback = (_gain(shared, age, 0) * (r0 - estimate[0])
                        + _gain(shared, age, 1) * (r1 - estimate[1])
                        + _gain(shared, age, 2) * (r2 - estimate[2]))
            u = u_ff + feedback - estimate[3]
            if not math.isfinite(u):
                u = u_ff if math.isfinite(u_ff) else 0.0
            u = min(max(u, -u_max), u_max)
            _plant_step(plant, states[1], u + disturbance)
            for i in range(4):
                total = 0.0
                for j in range(4):
                    total += transition[i, j] * estimate[j]
                predicted[i] = total + input_vector[i] * u
            estimate[:] = predicted
            _account(extremes[1], states[1, 0], u, u_max)
        slow = rho * slow + shock_std * shock
        if k + 1 == n_open:
            finals[0] = states[0]
        if k + 1 == n_closed:
            finals[1] = states[1]
    return gated


@_jit
def _account(extremes, depth, u, u_max):
    """Add one tick to a mode's shallowest depth, ``max |u|`` and samples at ``u_max``."""
    extremes[0] = min(extremes[0], depth)
    extremes[1] = max(extremes[1], abs(u))
    if abs(u) >= u_max:
        extremes[2] += 1.0
