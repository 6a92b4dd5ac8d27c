"""
The simulated plant's resets: ``initial_depth`` puts it at rest, in order with plans.

A mixin of ``PlantNode``. DDS orders nothing across writers, so the planner's plan may
reach the plant before the ``initial_depth`` it answers. A reset is decided at the tick
that applies it (``_take_reset``), under one lock with the plans (``_on_plan``): none
while a plan is in force, and one whose plan came first is applied before that plan
starts, never after. A reset draws the water's noise afresh from ``seed``, so a run from
an ``initial_depth`` is the same run whenever it starts; the water's parameters are
declared here too.
"""

import math

from . import interfaces as ifc
from .parameters import declare
from ..core.disturbances import WaterConditions, WaterPlant
from ..core.model import DepthModel


class PlantResets:
    """``initial_depth`` resets, the plans that hold them back, the water they redraw."""

    def _declare_water(self, damping):
        """Declare the water parameters (read-only, off by default); return the conditions."""
        values = {name: declare(self, name, default, text, low, high, read_only=True)
                  for name, default, text, low, high in (
            ('gauge_noise_std_m', 0.0, 'Depth-gauge noise, std per reading [m]', 0.0, 100.0),
            ('constant_disturbance_mps3', 0.0, 'Constant disturbance added to u [m/s^3]',
             -1e-3, 1e-3),
            ('slow_disturbance_std_mps3', 0.0, 'Slow disturbance, stationary std [m/s^3]',
             0.0, 1e-3),
            ('slow_disturbance_time_constant_s', 300.0, 'Slow disturbance correlation time [s]',
             1e-3, 1e7),
            ('plant_damping_per_s', damping, "The true plant's a [1/s] (model mismatch)",
             0.0, 1.0))}
        declare(self, 'seed', 0, 'Seed of the noise and the slow disturbance', 0, 2 ** 31 - 1,
                read_only=True)
        return WaterConditions(**values)

    def _take_reset(self):
        """
        Decide the ``initial_depth`` taken since the last tick, at this tick ``t_k``.

        Return the depth to reset to [m] (or ``None``) and whether the clock holds for a
        plan. Decided here, where the reset is applied, and not when the message is taken:
        between the two the clock may pass the start of a plan that came first, and a reset
        after the controller began that plan leaves the vehicle off at the end. The reset
        and the hold are decided under one lock with the plans
        (``_on_plan``): a plan between the two would be held for at ``t_k+1``, and a plan
        stamped after the reported hold would fly one tick off the water's draws.
        """
        with self._reset_lock:
            depth_m, self._requested_depth = self._requested_depth, None
            if depth_m is None or self._answered_already(depth_m):
                return depth_m, self._sync.expected('plan')
            in_force_until_ns = self._plan_end_ns
            if self._t_ns >= in_force_until_ns:
                self._reset_awaiting_plan = depth_m
                self._sync.expect('plan', self._p['plan_wait_s'])
                return depth_m, True
        self._reject(f'initial_depth {depth_m!r} ignored: a plan is in force until '
                     f't={in_force_until_ns * 1e-9:.3f} s')
        return None, self._sync.expected('plan')

    def _fresh_water(self, depth_m):
        """
        Return the plant at rest at ``depth_m`` with its noise drawn afresh from ``seed``.

        A reset starts the water's draws (gauge noise, slow disturbance) again, so that a
        run from an ``initial_depth`` is the same run, draw for draw, whenever it starts:
        with the same plan, stamped the same time after the reset, the closed loop
        gives the same true states to the bit (and an offline simulation of it can use
        the same draws).
        """
        return WaterPlant(self._water.conditions,
                          DepthModel(self.get_parameter('damping_per_s').value),
                          self._water.period_s, (depth_m, 0.0, 0.0),
                          self.get_parameter('seed').value)

    def _on_plan(self, msg):
        """
        Remember until when a plan is in force (no reset before it ends).

        A plan that came before the ``initial_depth`` it answers holds the clock for it
        (``_awaits_its_reset``), unless the plant follows the wall clock, which holds for
        nothing.
        """
        try:
            fields, start_ns = ifc.msg_to_plan_fields(msg)
            end_ns = start_ns + round(ifc.plan_duration_s(fields) * 1e9)
        except (ValueError, KeyError, OverflowError):
            return
        with self._reset_lock:
            if self._t_ns >= self._plan_end_ns:  # the planner's answers come only then
                if not self._wall_clock and self._awaits_its_reset(fields, start_ns):
                    self._sync.expect('reset', self._p['plan_wait_s'])
                self._latest_plan = (fields, start_ns)
            self._plan_end_ns = max(self._plan_end_ns, end_ns)
            self._reset_awaiting_plan = None
        self._sync.arrived('plan')
        self._publish_diagnostics()

    def _awaits_its_reset(self, fields, start_ns):
        """
        Tell whether a plan, come while none is in force, answers an unheard ``initial_depth``.

        The planner and the plant hear the same ``initial_depth``, and nothing orders the
        planner's plan after it here. Such a plan goes from rest at a depth to the surface,
        starts ahead of the clock, and this plant is not at rest at its start already, nor
        about to be (an ``initial_depth`` of that depth taken, or reset to and awaiting its
        plan). Without a hold, the clock could run past the start before the late
        ``initial_depth`` comes, and the vehicle would fly its plan from where it is, far
        off its start. The reset is applied before the plan starts, never after: one that
        comes later is refused.
        """
        depth_m = fields.get('start_depth')
        return (start_ns > self._t_ns and fields.get('target_depth') == 0.0
                and fields.get('start_velocity') == 0.0
                and fields.get('start_acceleration') == 0.0
                and depth_m not in (self._requested_depth, self._reset_awaiting_plan)
                and tuple(float(v) for v in self._x) != (depth_m, 0.0, 0.0))

    def _on_initial_depth(self, msg):
        """
        Take a request to move to rest at ``msg.data`` m; the next tick decides it.

        Of several taken between two ticks, the newest is decided (as the planner keeps the
        newest request of a storm).
        """
        if not (math.isfinite(msg.data) and msg.data >= 0.0):
            return self._reject(f'initial_depth {msg.data!r} must be a finite depth >= 0 m')
        with self._reset_lock:
            self._requested_depth = float(msg.data)
        self._sync.arrived('reset')

    def _answered_already(self, depth_m):
        """
        Tell whether the plan that came last while none was in force answers ``depth_m``.

        That is, it starts at rest at ``depth_m``, after this tick. Such a plan is the
        planner's answer to this very ``initial_depth``, delivered first
        (``_awaits_its_reset``): the reset is applied at this tick, before the plan starts.
        A plan that came during another one answers no ``initial_depth`` (the planner
        refuses them then): a stranger's plan from rest, stamped ahead, lets no reset
        through mid-maneuver.
        """
        if self._latest_plan is None:
            return False
        fields, start_ns = self._latest_plan
        return (start_ns > self._t_ns and fields.get('start_depth') == depth_m
                and fields.get('start_velocity', 0.0) == 0.0
                and fields.get('start_acceleration', 0.0) == 0.0)
