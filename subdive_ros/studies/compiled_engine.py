"""
The compiled engine: ``batch_engine``'s runs flown one at a time in machine code (numba).

A run is one scalar loop over its ticks, both modes side by side on the same water, each
stopping at its own ``t_final``: no arrays across runs, no per-tick call overhead. It
flies what the reference (``loop_engine``) and ``batch_engine`` fly: the same plant steps,
references (Horner's rule in ``w``), feedback law, filter and gate, so its outcomes are
theirs to round-off (``test_batch_engine``). The water's normals come from the run's own
generator, drawn by numpy in one call a run, in the order ``disturbances.WaterPlant``
reads them. The filter's gains (``batch_engine.filter_gains``) are shared by the runs.
The kernels are compiled once and cached on disk (``jit``); without numba,
``fly_chunk_compiled`` warns and flies with ``batch_engine`` instead.
"""

import math

import numpy as np

from .batch_engine import batch_transitions, filter_gains, fly_chunk, ModeRuns
from .jit import AVAILABLE, jit, warn_missing
from ..control.state_estimator import discretize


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
            warn_missing('the compiled engine flies with the numpy batch engine instead')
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
    gate = np.inf if noise.gate_sigmas is None else float(noise.gate_sigmas)
    bounds = gate * np.sqrt(variances)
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
                              shared, drawn, transition, input_vector, update, bounds,
                              finals[run], extremes[run])
    modes = tuple(ModeRuns(finals[:, m].T.copy(), extremes[:, m, 0].copy(),
                           extremes[:, m, 1].copy(), extremes[:, m, 2].copy())
                  for m in range(2))
    return modes[0], modes[1], gated


def _shape(plan):
    """Return a plan's ``(n, 4)`` ``t_f``, ``lam``, ``expm1(lam)`` (1 at 0), target depth."""
    eps = np.where(plan.lam == 0.0, 1.0, np.expm1(plan.lam))
    return np.stack([plan.t_f_s, plan.lam, eps, plan.target_depth_m], axis=1)


@jit
def _w(time_s, shape):
    """Return a plan's ``w`` at ``time_s`` (clipped to ``[0, t_f]``), as ``ProfileBatch._w``."""
    s = min(max(time_s / shape[0], 0.0), 1.0)
    if shape[1] == 0.0:
        return s
    return math.expm1(shape[1] * s) / shape[2]


@jit
def _horner(coefficients, w):
    """Return the polynomial ``coefficients`` (power, lowest first) at ``w``."""
    value = coefficients[-1]
    for i in range(coefficients.size - 2, -1, -1):
        value = value * w + coefficients[i]
    return value


@jit
def _fly_run(n_open, n_closed, start, plant, constant, shapes, open_polynomial,
             closed_polynomials, shared, normals, transition, input_vector, update, bounds,
             finals, extremes):
    """
    Fly one run's two modes; write ``finals`` ``(2, 3)`` and ``extremes`` ``(2, 3)``.

    ``extremes`` per mode: the shallowest depth, ``max |u|``, the samples at ``u_max``;
    ``bounds`` the gate's largest innovation per tick. Returns whether the gate would have
    refused a closed-loop reading before ``t_final``. The states are scalars (registers),
    each sum taken in ``batch_engine``'s order.
    """
    period, a, u_max = shared[0], shared[1], shared[2]
    noise_std, slow_std, rho, shock_std = shared[4], shared[5], shared[6], shared[7]
    p01, p02, p12, p22 = plant[1], plant[2], plant[5], plant[8]
    g0, g1, g2 = plant[9], plant[10], plant[11]
    f01, f02, f03 = transition[0, 1], transition[0, 2], transition[0, 3]
    f12, f13, f23 = transition[1, 2], transition[1, 3], transition[2, 3]
    f00, f11, f22, f33 = transition[0, 0], transition[1, 1], transition[2, 2], transition[3, 3]
    h0, h1, h2 = input_vector[0], input_vector[1], input_vector[2]
    x0, x1, x2 = start[0], start[1], start[2]
    y0, y1, y2 = start[0], start[1], start[2]
    z0, z1, z2, z3 = start[0], start[1], start[2], 0.0
    open_min, open_peak, open_saturated = x0, 0.0, 0.0
    closed_min, closed_peak, closed_saturated = y0, 0.0, 0.0
    slow = slow_std * normals[0]
    drawn = 1
    open_now = _horner(open_polynomial, _w(0.0, shapes[0]))
    w = _w(0.0, shapes[1])
    r0 = _horner(closed_polynomials[0], w) + shapes[1, 3]
    r1 = _horner(closed_polynomials[1], w)
    r2 = _horner(closed_polynomials[2], w)
    closed_now = r2 + a * r1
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
            drive = u + disturbance
            x0, x1, x2 = (x0 + p01 * x1 + p02 * x2 + g0 * drive,
                          x1 + p12 * x2 + g1 * drive, p22 * x2 + g2 * drive)
            open_min = min(open_min, x0)
            open_peak = max(open_peak, abs(u))
            if abs(u) >= u_max:
                open_saturated += 1.0
            if k + 1 == n_open:
                finals[0, 0], finals[0, 1], finals[0, 2] = x0, x1, x2
        if k < n_closed:
            innovation = y0 + gauge - z0
            if abs(innovation) > bounds[k]:
                gated = True
            z0 += update[k, 0] * innovation
            z1 += update[k, 1] * innovation
            z2 += update[k, 2] * innovation
            z3 += update[k, 3] * innovation
            w = _w(later, shapes[1])
            n0 = _horner(closed_polynomials[0], w) + shapes[1, 3]
            n1 = _horner(closed_polynomials[1], w)
            n2 = _horner(closed_polynomials[2], w)
            closed_next = n2 + a * n1
            u_ff = (closed_next - closed_now) / period
            age = k * period
            u = u_ff + (_gain(shared, age, 0) * (r0 - z0) + _gain(shared, age, 1) * (r1 - z1)
                        + _gain(shared, age, 2) * (r2 - z2)) - z3
            if not math.isfinite(u):
                u = u_ff if math.isfinite(u_ff) else 0.0
            u = min(max(u, -u_max), u_max)
            closed_now, r0, r1, r2 = closed_next, n0, n1, n2
            drive = u + disturbance
            y0, y1, y2 = (y0 + p01 * y1 + p02 * y2 + g0 * drive,
                          y1 + p12 * y2 + g1 * drive, p22 * y2 + g2 * drive)
            z0, z1, z2, z3 = (f00 * z0 + f01 * z1 + f02 * z2 + f03 * z3 + h0 * u,
                              f11 * z1 + f12 * z2 + f13 * z3 + h1 * u,
                              f22 * z2 + f23 * z3 + h2 * u, f33 * z3)
            closed_min = min(closed_min, y0)
            closed_peak = max(closed_peak, abs(u))
            if abs(u) >= u_max:
                closed_saturated += 1.0
            if k + 1 == n_closed:
                finals[1, 0], finals[1, 1], finals[1, 2] = y0, y1, y2
        slow = rho * slow + shock_std * shock
    extremes[0, 0], extremes[0, 1], extremes[0, 2] = open_min, open_peak, open_saturated
    extremes[1, 0], extremes[1, 1], extremes[1, 2] = closed_min, closed_peak, closed_saturated
    return gated


@jit
def _gain(shared, age_s, i):
    """Return entry ``i`` of ``tracking_controller.GainSchedule.gain(age_s)``."""
    soft, full = shared[8 + i], shared[11 + i]
    soft_until, full_from = shared[14], shared[15]
    if age_s >= full_from:
        return full
    if age_s <= soft_until:
        return soft
    return soft + ((age_s - soft_until) / (full_from - soft_until)) * (full - soft)
