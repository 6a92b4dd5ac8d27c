"""
The submarine depth model of the paper, ``h''' + a h'' = u``, and its exact integration.

State vector ``x = (x1, x2, x3)``: depth [m, positive down, surface at 0], vertical
velocity [m/s], vertical acceleration [m/s^2]. Input ``u`` [m/s^3], ``|u| <= u_max``.
Arrays of states over time are ``(3, n_times)``; time arrays are ``(n_times,)``.
"""

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

DEFAULT_DAMPING_PER_S = 0.005
DEFAULT_U_MAX = 2.5e-5
DEEPEST_OCEAN_M = 11000.0
"""No depth beyond the deepest ocean trench is a sensible request [m]."""


@dataclass(frozen=True)
class DepthModel:
    """
    Parameters of ``x1' = x2, x2' = x3, x3' = -a x3 + u``.

    ``damping_per_s`` is the paper's ``a`` [1/s]; ``u_max`` bounds ``|u|`` [m/s^3].
    """

    damping_per_s: float = DEFAULT_DAMPING_PER_S
    u_max: float = DEFAULT_U_MAX

    def __post_init__(self):
        """Refuse parameters that make no physical sense."""
        if not (np.isfinite(self.damping_per_s) and self.damping_per_s >= 0.0):
            raise ValueError(f'damping a must be finite and >= 0, got {self.damping_per_s!r}')
        if not (np.isfinite(self.u_max) and self.u_max > 0.0):
            raise ValueError(f'u_max must be finite and > 0, got {self.u_max!r}')

    @property
    def a_matrix(self):
        """Return the state matrix A of ``x' = A x + B u``."""
        return np.array([[0.0, 1.0, 0.0],
                         [0.0, 0.0, 1.0],
                         [0.0, 0.0, -self.damping_per_s]])

    @property
    def b_vector(self):
        """Return the input vector B of ``x' = A x + B u``."""
        return np.array([0.0, 0.0, 1.0])

    def derivative(self, state, u):
        """Return ``x'`` for a state ``(3,)`` or ``(3, n)`` and an input ``u``."""
        state = np.asarray(state, dtype=float)
        return np.array([state[1], state[2], -self.damping_per_s * state[2] + u])

    def zoh_matrices(self, period_s):
        """
        Exact discretization ``x[k+1] = Phi x[k] + Gamma u[k]`` for ``u`` held over ``period_s``.

        Computed from the matrix exponential of the augmented system ``[[A, B], [0, 0]]``,
        so that it holds for any ``a`` (including 0) without a hand-derived formula.
        """
        return ramp_transition(self, period_s)[:, :4]

    def step_held(self, state, u, period_s):
        """Advance ``state`` by ``period_s`` seconds with ``u`` held constant (exact)."""
        transition = self.zoh_matrices(period_s)
        return transition[:, :3] @ np.asarray(state, dtype=float) + transition[:, 3] * u

    def integrate(self, u_of_t, initial_state, times_s, rtol=1e-11, atol=1e-12):
        """
        Integrate a continuous input ``u_of_t(t)`` with an adaptive high-order method.

        Returns the states ``(3, len(times_s))`` at ``times_s``. This is the independent
        check of the planners: it knows nothing of how ``u_of_t`` was built. (scipy's
        integrators are imported here: they cost every node process 0.3 s at start-up.)
        """
        from scipy.integrate import solve_ivp
        times_s = np.asarray(times_s, dtype=float)
        solution = solve_ivp(lambda t, x: self.derivative(x, u_of_t(t)),
                             (times_s[0], times_s[-1]), np.asarray(initial_state, dtype=float),
                             method='DOP853', t_eval=times_s, rtol=rtol, atol=atol)
        if not solution.success:
            raise RuntimeError(f'integration failed: {solution.message}')
        return solution.y


def ramp_transition(model, duration_s):
    """
    Exact transition over ``duration_s`` of the state driven by ``u(t) = u0 + r t``.

    Returns the ``(3, 5)`` matrix ``M`` with ``x(duration) = M @ (x1, x2, x3, u0, r)``,
    from the exponential of the augmented system whose extra states are ``u`` and ``r``.
    """
    augmented = np.zeros((5, 5))
    augmented[:3, :3] = model.a_matrix
    augmented[:3, 3] = model.b_vector
    augmented[3, 4] = 1.0
    return expm(augmented * duration_s)[:3, :]
