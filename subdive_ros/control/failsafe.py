"""
The vehicle's own fallback when its commands stop: a stop to rest, then a depth hold.

In ``h''' + a h'' = u`` the command ``u = 0`` keeps the velocity, so a failsafe that only
stops commanding lets the vehicle coast. ``Failsafe`` stands for a vehicle's autopilot:
engaged from the true state and the command it holds, it flies ``stops.plan_stop``
within its own ``u_max`` (the command continuous, never above the surface), one exact
step mean at a time, then holds the depth it stopped at with an LQR on the true state,
clamped to ``u_max``. Once engaged it stays engaged until ``release``: the plan the
commands came from no longer describes where the vehicle is. Units: s, m (positive
down), m/s, m/s^2, ``u`` m/s^3.
"""

from dataclasses import replace

import numpy as np

from .tracking_controller import lqr_gain
from ..core.model import DepthModel
from ..core.search import ManeuverRequest, NoAdmissibleProfile
from ..core.stops import plan_stop

STOPPING = 'stopping'
"""Phase: flying the stop to rest."""
HOLDING = 'holding'
"""Phase: holding the depth it stopped at."""


class Failsafe:
    """A min-time stop to rest from wherever the commands stopped, then a depth hold."""

    def __init__(self, model, u_max, period_s):
        """Prepare a failsafe within ``u_max`` [m/s^3] that commands every ``period_s`` [s]."""
        if not (np.isfinite(u_max) and 0.0 < u_max):
            raise ValueError(f'u_max must be a finite number > 0, got {u_max!r}')
        self.model = DepthModel(model.damping_per_s, u_max)
        self._gain = lqr_gain(self.model, period_s)
        self._stop, self._since_s, self.hold_depth_m = None, 0.0, None
        self.stop_duration_s, self.note = 0.0, ''

    @property
    def engaged(self):
        """Return whether the failsafe commands the vehicle."""
        return self.hold_depth_m is not None or self._stop is not None

    @property
    def phase(self):
        """Return ``STOPPING``, ``HOLDING`` or ``None`` (not engaged)."""
        if self._stop is not None:
            return STOPPING
        return HOLDING if self.hold_depth_m is not None else None

    def engage(self, t_s, state, u_held):
        """
        Take over at ``t_s`` from ``state`` (depth, velocity, acceleration), ``u_held`` in force.

        Returns what it does, in words. A vehicle at rest with no command is held where it
        is. One rising too fast to stop below the surface gets the fastest stop, which
        rises least, and the note says so.
        """
        u_start = float(np.clip(u_held, -self.model.u_max, self.model.u_max))
        request = ManeuverRequest(float(state[0]), float(state[0]), float(state[1]),
                                  float(state[2]), u_start, self.model)
        self._since_s, self.stop_duration_s = t_s, 0.0
        try:
            self._stop = plan_stop(request)
            self.note = (f'stopping within u_max {self.model.u_max:g} m/s^3: at rest in '
                         f'{self._stop.duration_s:.3f} s at {self._stop.target_depth_m:.3f} m')
        except NoAdmissibleProfile as refusal:
            if str(refusal).startswith('already at rest'):
                self._stop, self.hold_depth_m = None, float(state[0])
                self.note = f'at rest: holding {self.hold_depth_m:.3f} m'
                return self.note
            self._stop = plan_stop(replace(request, depth_floor_m=None))
            self.note = (f'{refusal}; the fastest stop, at rest in '
                         f'{self._stop.duration_s:.3f} s at {self._stop.target_depth_m:.3f} m')
        self.stop_duration_s = self._stop.duration_s
        return self.note

    def command(self, t_s, state, period_s):
        """
        Return the command to hold over ``[t_s, t_s + period_s]`` [m/s^3], within ``u_max``.

        During the stop, the exact mean of its command over the period; from the stop's
        end on, the LQR hold of the depth it ended at, on the true ``state``.
        """
        if self._stop is not None:
            elapsed_s = t_s - self._since_s
            if elapsed_s < self._stop.duration_s:
                mean = self._stop.u_integral(elapsed_s, elapsed_s + period_s) / period_s
                return float(np.clip(mean, -self.model.u_max, self.model.u_max))
            self.hold_depth_m, self._stop = self._stop.target_depth_m, None
            self.note = f'stopped: holding {self.hold_depth_m:.3f} m'
        error = np.asarray(state, dtype=float) - (self.hold_depth_m, 0.0, 0.0)
        u = -float(self._gain @ error)
        return float(np.clip(u, -self.model.u_max, self.model.u_max)) if np.isfinite(u) else 0.0

    def release(self):
        """Disengage: commands are followed again."""
        self._stop, self.hold_depth_m, self.note = None, None, ''
