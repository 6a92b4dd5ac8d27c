"""
The model's response to piecewise-polynomial commands, in closed form, and a Newton solver.

The min-time planners describe a command by a few knots: steps (a bang-bang bound) or
ramps (a rate-limited profile). The state they drive follows from the ramp transition,
whose entries are ``t^k phi_k(a t)``, stable through ``a t = 0``; ``end_state`` gives the
end of such a command with its exact Jacobian in the interval lengths, which ``newton``
solves. Units: s, m (positive down), m/s, m/s^2, ``u`` m/s^3, rates m/s^3 per s.
"""

import math

import numpy as np
from numpy.polynomial import polynomial as npoly

END_TOLERANCE = (1e-6, 1e-9, 1e-11)
"""How far from rest on the target a profile may end: depth m, velocity m/s, acc m/s^2."""
_PHI_SERIES = [1.0 / np.array([float(math.factorial(n + order)) for n in range(18)])
               for order in range(5)]
"""Taylor coefficients of ``phi_order``, to order 17: below 4e-15 relative for ``|z| < 1``."""


def _phi(order, z):
    """
    Return ``sum_n (-z)^n / (n + order)!`` for ``z = a t``: stable through ``z = 0``.

    ``t phi_1(a t)``, ``t^2 phi_2(a t)`` and ``t^3 phi_3(a t)`` are the responses of the
    model's acceleration, velocity and depth to a unit step of ``u`` [SI units]. Below
    ``|z| = 1`` the series (Horner), above it the closed form, which no longer cancels.
    """
    z = np.asarray(z, dtype=float)
    series = npoly.polyval(-z, _PHI_SERIES[order])
    with np.errstate(all='ignore'):
        head = npoly.polyval(-z, _PHI_SERIES[0][:order])
        direct = (-1.0) ** order * (np.exp(-z) - head) / z ** order
    return np.where(np.abs(z) < 1.0, series, direct)


def step_responses(damping_per_s, t_s):
    """Return the step responses ``(acc, velocity, depth)`` at times ``t_s`` [s]."""
    t_s = np.asarray(t_s, dtype=float)
    z = damping_per_s * t_s
    return tuple(t_s ** k * _phi(k, z) for k in (1, 2, 3))


def transitions(damping_per_s, durations_s):
    """
    Return ``ramp_transition`` for many durations at once, in closed form: ``(n, 3, 5)``.

    ``M @ (x1, x2, x3, u0, r)`` is the state after ``duration`` under ``u = u0 + r t``.
    The entries are the responses ``t^k phi_k(a t)``, stable through ``a t = 0``; the
    tests check them against the matrix exponential of ``model.ramp_transition``. Used
    instead of it because the planners evaluate hundreds of transitions (``expm`` costs
    0.02 to 3 ms each) and because ``expm`` loses about 1e-10 relative over 1000 s.
    """
    t = np.atleast_1d(np.asarray(durations_s, dtype=float))
    z = damping_per_s * t
    acc_step, vel_step, depth_step = (t ** k * _phi(k, z) for k in (1, 2, 3))
    depth_ramp = t ** 4 * _phi(4, z)
    zeros, ones = np.zeros_like(t), np.ones_like(t)
    rows = [[ones, t, vel_step, depth_step, depth_ramp],
            [zeros, ones, acc_step, vel_step, depth_step],
            [zeros, zeros, np.exp(-z), acc_step, vel_step]]
    return np.moveaxis(np.array(rows), -1, 0)


def end_state(model, start_state, durations_s, jumps, order, start_u=0.0):
    """
    Return the end state and its Jacobian with respect to ``durations_s``: ``(3,), (3, n)``.

    The input is ``u(t) = start_u + sum_j jumps_j (t - t_j)_+^order`` (order 0: steps,
    1: ramps), with knot ``t_j`` at the start of interval ``j``, the end at the sum of the
    durations. The response to each term is a column of the ramp transition, its
    derivative the column before it, so the Jacobian is exact.
    """
    durations_s = np.asarray(durations_s, dtype=float)
    total = float(np.sum(durations_s))
    to_go = total - np.concatenate(((0.0,), np.cumsum(durations_s)[:-1]))
    matrices = transitions(model.damping_per_s, np.concatenate(((total,), to_go)))
    unforced = matrices[0, :, :3] @ np.asarray(start_state, dtype=float)
    free = unforced + start_u * matrices[0, :, 3]
    jumps = np.asarray(jumps, dtype=float)[:, np.newaxis]
    response = matrices[1:, :, 3 + order] * jumps
    slope = matrices[1:, :, 2 + order] * jumps
    drift = model.a_matrix @ unforced + start_u * matrices[0, :, 2]
    jacobian = drift[:, np.newaxis] + np.cumsum(slope, axis=0).T
    return free + response.sum(axis=0), jacobian


def relative_start(request):
    """Return the start state relative to the target at rest: ``(3,)`` [m, m/s, m/s^2]."""
    return np.array([request.start_depth_m - request.target_depth_m,
                     request.start_velocity_mps, request.start_acceleration_mps2])


def newton(residual_and_jacobian, guess, scale, iterations=40):
    """
    Solve ``residual(x) = 0`` for ``x >= 0`` by damped, projected Newton steps.

    ``scale`` weighs the three residuals (depth, velocity, acceleration) into one merit.
    Returns the solution, or ``None`` when Newton stalls short of it.
    """
    x = np.maximum(np.asarray(guess, dtype=float), 0.0)
    residual, jacobian = residual_and_jacobian(x)
    for _ in range(iterations):
        merit = np.linalg.norm(scale * residual)
        step = np.linalg.lstsq(jacobian, -residual, rcond=None)[0]
        if merit < 1e-13 or np.all(np.abs(step) <= 1e-13 * np.abs(x)):
            break
        for damping in 0.5 ** np.arange(20):
            trial = np.maximum(x + damping * step, 0.0)
            trial_residual, trial_jacobian = residual_and_jacobian(trial)
            if np.linalg.norm(scale * trial_residual) < merit:
                break
        else:
            break
        x, residual, jacobian = trial, trial_residual, trial_jacobian
    return x if np.linalg.norm(scale * residual) < 1e-10 else None


def residual_scale(start, time_s):
    """Return weights that make depth, velocity and acceleration errors comparable."""
    reach = max(abs(start[0]), abs(start[1]) * time_s, abs(start[2]) * time_s ** 2, 1e-3)
    return np.array([1.0, time_s, time_s ** 2]) / reach
