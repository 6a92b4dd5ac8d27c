"""
A Kalman filter for depth, velocity, acceleration and the input disturbance, from depth alone.

The vehicle measures depth only. The filter runs on the exact zero-order-hold model of
``h''' + a h'' = u + b`` at the control period, with the state augmented by the input
disturbance ``b`` [m/s^3] (a buoyancy error): ``z = (x1, x2, x3, b)``, depth [m, positive
down], velocity [m/s], acceleration [m/s^2], bias [m/s^3]. A constant ``b`` is thus
estimated and, subtracted by the controller, rejected: integral action without an
integrator to wind up, since the filter is driven by the command actually applied.

The noise model is ``FilterNoise``: continuous-time random walks discretized exactly (Van
Loan) at the step length. A reading is refused (the step is then a prediction only) when
it is not finite or its innovation is beyond ``gate_sigmas`` standard deviations.
"""

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from ..core.model import DepthModel

N_STATES = 4
"""Estimated quantities: depth, velocity, acceleration, bias."""


@dataclass(frozen=True)
class FilterNoise:
    """
    Noise intensities and initial uncertainty of the filter (units in the names).

    ``initial_std`` are the standard deviations of the start estimate:
    (depth [m], velocity [m/s], acceleration [m/s^2], bias [m/s^3]).
    ``gate_sigmas`` refuses readings whose innovation exceeds that many standard
    deviations (``None``: no gate).

    ``b`` is a random walk of ``bias_walk_mps3_per_sqrt_s``: over ``t`` seconds its
    standard deviation grows by that times ``sqrt(t)``, which sets how fast the filter
    follows a slowly varying disturbance (and a model mismatch, which looks like one:
    ``(a_plant - a) x3``). ``x3`` takes a small white acceleration noise of
    ``acceleration_walk_mps2_per_sqrt_s`` (unmodelled dynamics); the gauge reads depth
    with white noise of ``gauge_noise_std_m`` per reading.
    """

    gauge_noise_std_m: float = 0.05
    bias_walk_mps3_per_sqrt_s: float = 2.0e-7
    acceleration_walk_mps2_per_sqrt_s: float = 1.0e-8
    initial_std: tuple = (0.05, 1.0e-3, 1.0e-5, 2.5e-6)
    gate_sigmas: float = 8.0

    def __post_init__(self):
        """Refuse noise levels a filter cannot use."""
        values = (self.gauge_noise_std_m, self.bias_walk_mps3_per_sqrt_s,
                  self.acceleration_walk_mps2_per_sqrt_s, *self.initial_std)
        valid = all(np.isfinite(v) and v >= 0.0 for v in values)
        if len(self.initial_std) != N_STATES or not valid:
            raise ValueError('filter noise levels must be finite and >= 0 '
                             f'(and {N_STATES} initial stds)')
        if self.gauge_noise_std_m == 0.0:
            raise ValueError('gauge_noise_std_m must be > 0 (a perfect gauge has no filter)')
        if self.gate_sigmas is not None and not self.gate_sigmas > 0.0:
            raise ValueError(f'gate_sigmas must be > 0 or None, got {self.gate_sigmas!r}')

    @property
    def spectral_density(self):
        """Return the continuous process-noise density on ``z`` ``(4, 4)``."""
        return np.diag([0.0, 0.0, self.acceleration_walk_mps2_per_sqrt_s ** 2,
                        self.bias_walk_mps3_per_sqrt_s ** 2])


def augmented_matrix(model):
    """Return the continuous state matrix ``(4, 4)`` of the model augmented with the bias."""
    a_matrix = np.zeros((N_STATES, N_STATES))
    a_matrix[:3, :3] = model.a_matrix
    a_matrix[:3, 3] = model.b_vector
    return a_matrix


def discretize(model, noise, dt_s):
    """
    Return ``(F (4, 4), G (4,), Q (4, 4))`` of the augmented model over ``dt_s`` [s].

    ``z[k+1] = F z[k] + G u[k] + w[k]``, ``cov(w) = Q``, exact for ``u`` held over the step
    (Van Loan's matrix exponential for ``F`` and ``Q``; ``G`` from the ZOH of the model).
    """
    a_matrix = augmented_matrix(model)
    van_loan = np.zeros((2 * N_STATES, 2 * N_STATES))
    van_loan[:N_STATES, :N_STATES] = -a_matrix
    van_loan[:N_STATES, N_STATES:] = noise.spectral_density
    van_loan[N_STATES:, N_STATES:] = a_matrix.T
    blocks = expm(van_loan * dt_s)
    transition = blocks[N_STATES:, N_STATES:].T
    covariance = transition @ blocks[:N_STATES, N_STATES:]
    gamma = np.append(model.zoh_matrices(dt_s)[:, 3], 0.0)
    return transition, gamma, 0.5 * (covariance + covariance.T)


def steady_state_gain(model, period_s, noise=FilterNoise()):
    """
    Return the steady-state Kalman gain ``(4,)`` of the filter (update step, per metre).

    From the discrete algebraic Riccati equation of the predicted covariance, solved in
    coordinates scaled by ``noise.initial_std`` for conditioning. Used to analyse the
    closed loop; the filter itself runs the time-varying recursion from its start.
    """
    transition, _, process = discretize(model, noise, period_s)
    scale = np.asarray(noise.initial_std, dtype=float)
    scaled_f = transition * scale[np.newaxis, :] / scale[:, np.newaxis]
    scaled_q = process / np.outer(scale, scale)
    scaled_h = np.eye(N_STATES)[:1] * scale[0]
    variance = np.array([[noise.gauge_noise_std_m ** 2]])
    scaled_p = solve_discrete_are(scaled_f.T, scaled_h.T, scaled_q, variance)
    predicted = scaled_p * np.outer(scale, scale)
    return predicted[:, 0] / (predicted[0, 0] + variance[0, 0])


class DepthKalmanFilter:
    """
    Estimate ``(x1, x2, x3, b)`` from depth readings and the commands applied.

    ``model`` is the planner's (nominal ``a``); ``period_s`` the control period [s];
    ``initial_state`` the known start ``(3,)`` (or ``(3, n)`` for ``n`` runs in lockstep);
    ``initial_bias_mps3`` the bias guess (0). One control step is ``update(reading)`` then,
    once the command is applied, ``predict(u)``.

    A batch of ``n`` filters (the robustness Monte Carlo) shares one covariance, since the
    covariance does not depend on the data; its readings are accepted or refused as a whole.
    """

    def __init__(self, model=DepthModel(), period_s=0.1, initial_state=(0.0, 0.0, 0.0),
                 noise=FilterNoise(), initial_bias_mps3=0.0):
        if not period_s > 0.0:
            raise ValueError(f'period must be > 0 s, got {period_s!r}')
        start = np.asarray(initial_state, dtype=float)
        if start.shape[0] != 3 or not np.all(np.isfinite(start)):
            raise ValueError('initial state must be finite (depth, velocity, acceleration)')
        self.model = model
        self.noise = noise
        self.period_s = float(period_s)
        bias = np.broadcast_to(np.asarray(initial_bias_mps3, dtype=float), start.shape[1:])
        self._z = np.concatenate((start, bias[np.newaxis]), axis=0)
        self._p = np.diag(np.square(noise.initial_std))
        self._nominal = discretize(model, noise, self.period_s)
        self.steps_since_reading = 0

    @property
    def estimate(self):
        """Return ``(x1, x2, x3, b)`` ``(4,)`` (``(4, n)`` in lockstep); a copy."""
        return self._z.copy()

    @property
    def state_estimate(self):
        """Return ``(x1, x2, x3)``: depth [m], velocity [m/s], acceleration [m/s^2]."""
        return self._z[:3].copy()

    @property
    def bias_estimate(self):
        """Return the estimated input disturbance ``b`` [m/s^3]."""
        return self._z[3].copy()

    @property
    def covariance(self):
        """Return the covariance of the estimate ``(4, 4)`` (shared by lockstep runs)."""
        return self._p.copy()

    def predict(self, u, dt_s=None):
        """
        Propagate over ``dt_s`` (default: the period) with command ``u`` [m/s^3] held.

        ``u`` must be the command actually applied (after any clipping), a number or ``(n,)``.
        """
        if dt_s is None or abs(dt_s - self.period_s) <= 1e-9 * self.period_s:
            transition, gamma, process = self._nominal
        elif dt_s > 0.0 and np.isfinite(dt_s):
            transition, gamma, process = discretize(self.model, self.noise, dt_s)
        else:
            raise ValueError(f'prediction step must be finite and > 0 s, got {dt_s!r}')
        u = np.asarray(u, dtype=float)
        if not np.all(np.isfinite(u)):
            raise ValueError('applied command must be finite')
        self._z = transition @ self._z + np.multiply.outer(gamma, u)
        self._p = transition @ self._p @ transition.T + process
        self.steps_since_reading += 1

    def update(self, depth_m, noise_std_m=None):
        """
        Correct the estimate with a depth reading [m]; return whether it was accepted.

        A reading (or, in lockstep, a batch of them) that is not finite, or whose
        innovation is beyond the gate, is refused: the estimate is left as predicted.
        ``noise_std_m``: the reading's own noise [m] (a sensor that states its variance);
        ``None``: the filter's ``gauge_noise_std_m``.
        """
        depth = np.asarray(depth_m, dtype=float)
        if depth.shape != self._z.shape[1:] or not np.all(np.isfinite(depth)):
            return False
        noise_variance = (self.noise.gauge_noise_std_m if noise_std_m is None
                          else noise_std_m) ** 2
        innovation = depth - self._z[0]
        variance = self._p[0, 0] + noise_variance
        gate = self.noise.gate_sigmas
        if gate is not None and np.any(np.abs(innovation) > gate * np.sqrt(variance)):
            return False
        gain = self._p[:, 0] / variance
        self._z = self._z + np.multiply.outer(gain, innovation)
        joseph = np.eye(N_STATES) - np.outer(gain, np.eye(N_STATES)[0])
        self._p = (joseph @ self._p @ joseph.T
                   + np.outer(gain, gain) * noise_variance)
        self.steps_since_reading = 0
        return True

    def step(self, u_applied, depth_m):
        """Predict with the command held over the last period, then update; see ``update``."""
        self.predict(u_applied)
        return self.update(depth_m)
