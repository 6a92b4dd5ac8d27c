"""
The planner's services and replans ahead of the clock: ``~/hold``, ``~/surface``.

A mixin of ``PlannerNode``: the stop and the surfacing are planned from the reference of
the plan in force at a switch far enough ahead of the clock, the command continuous, and
published as a ``target_depth`` replan is. It also judges a raised ``margin`` against the
plan in force (``limits``: a limit change never strands the vehicle).
"""

from ..control.plan_schedule import remaining_peak
from ..core.search import NoAdmissibleProfile

HELD_PERIOD_S = 0.1
"""The controller's default period [s]: the plan in force is judged by its held commands."""
REPLAN_ATTEMPTS = 4
"""Replans tried, each with a longer lead, before a request is refused as too slow."""


class PlannerServices:
    """``~/hold``, ``~/surface``, replans ahead of the clock and the margin check."""

    def _hold_is_the_plan(self, response, active, refusal):
        """
        Answer a hold with the plan in force: no stop from the switch keeps below the surface.

        The plan in force then ends at rest at its target, which is never above the
        surface: it is the stop. Nothing is published.
        """
        response.success = True
        response.message = (f'hold: the plan in force is the stop, at rest at '
                            f'{active["fields"]["target_depth"]:g} m at '
                            f't={active["end_ns"] * 1e-9:.3f} s ({refusal})')
        self.get_logger().warning(response.message)
        self._last_service = response.message
        self._publish_diagnostics()
        return response

    def _serve(self, response, what, plan_switch):
        """
        Answer ``~/hold`` or ``~/surface``: plan with ``plan_switch`` from the plan in force.

        ``plan_switch`` is ``planner.plan_to_rest`` or ``plan_to_surface``, called from the
        reference state of the plan in force (the one the controller flies and latches on
        ``plan_in_force``) at a switch far enough ahead (``_replan_ahead``), the command
        continuous. Once that plan has ended the vehicle is held at rest at its target, from
        where ``surface`` plans (``replan`` starts from rest there). The plan is published as
        a ``target_depth`` replan is. Refused, with the reason and nothing published, before
        the plan in force is known, on an ambiguous clock, with no plan known, for a hold
        when the vehicle is already at rest, or when no admissible maneuver exists. A hold
        (or a surfacing, when the plan in force ends at the surface) that could only switch
        after that plan's end is refused too: the vehicle will be at rest there by then. A
        hold from where no stop keeps below the surface is answered by the plan in force
        (``_hold_is_the_plan``). Both plan min-time (``stops.plan_stop`` and
        ``min_time``), in milliseconds.
        """
        now_ns = self.get_clock().now().nanoseconds
        active = self._active
        try:
            if not self.active:
                raise ValueError(self._inactive())
            if not self._grace.over:
                raise ValueError('starting up: the plan in force is not known yet')
            self._check_clock(now_ns)
            if active is None:
                raise ValueError(f'no plan known to {what} from (send initial_depth or '
                                 'target_depth)')
            target_m = active['fields']['target_depth']
            moot = what == 'hold' or target_m == 0.0  # once the plan has ended
            if now_ns >= active['end_ns'] and moot:
                raise ValueError(f'the maneuver has ended: the vehicle is at rest at '
                                 f'{target_m:g} m already')
            limit = (1.0 - self._p['margin']) * self._model.u_max
            delay_ns = round(self._p['start_delay_s'] * 1e9)
            try:
                start_ns, plan, jump = self._replan_ahead(
                    active, lambda trajectory, since_s: plan_switch(trajectory, since_s, limit),
                    now_ns, delay_ns)
            except NoAdmissibleProfile as refusal:  # from rest at the end, a stop has none
                start_ns = self._sim_now_ns() + delay_ns  # the earliest switch left
                if what == 'hold' and start_ns < active['end_ns']:
                    return self._hold_is_the_plan(response, active, refusal)
                if not moot or start_ns < active['end_ns']:
                    raise
            if moot and start_ns >= active['end_ns']:
                raise ValueError(f'the maneuver ends at t={active["end_ns"] * 1e-9:.3f} s, '
                                 'before a switch can be planned ahead of the clock: the '
                                 f'vehicle will be at rest at {target_m:g} m then')
        except ValueError as error:  # incl. NoAdmissibleProfile
            response.success, response.message = False, f'{what} refused: {error}'
            self.get_logger().error(response.message)
            self._last_service = response.message
            self._publish_diagnostics()
            return response
        self._publish_plan(start_ns, plan, jump, f'~/{what}')
        response.success = True
        response.message = (f'{what}: plan t_f={plan.trajectory.duration_s:.3f} s from '
                            f'{plan.to_fields()["start_depth"]:g} m, switch at '
                            f't={start_ns * 1e-9:.3f} s ({plan.note})')
        self._last_service = response.message
        return response

    def _replan_ahead(self, active, plan_switch, now_ns, delay_ns):
        """
        Return ``(switch_ns, plan, command_jump)`` of a replan whose switch is still ahead.

        ``plan_switch(trajectory, since_start_s)`` returns the ``planner.Replan`` from the
        plan in force at that time (to a target depth, to rest or to the surface).

        Planning takes wall time, during which simulated time runs on (tens of times
        faster in lockstep: a 60 ms replan is seconds of it). The clock is read again after
        planning (``_sim_now_ns``: the newest ``/clock``, which the executor, busy here,
        has not delivered): if less than ``start_delay_s`` is left before the switch (the plan must
        still reach the controller, and wall latency is simulated time too), the replan is
        done again with a lead of ``start_delay_s`` plus twice the simulated time the last
        attempt took, up to ``REPLAN_ATTEMPTS``; then the request is refused.
        The controller refuses a switch that still arrives late (``control_loop``).
        """
        lead_ns = delay_ns
        for _ in range(REPLAN_ATTEMPTS):
            since_start_s = max(0.0, (now_ns + lead_ns - active['start_ns']) * 1e-9)
            switch = plan_switch(active['plan'].trajectory, since_start_s)
            switch_ns = active['start_ns'] + round(switch.switch_after_start_s * 1e9)
            after_ns = self._sim_now_ns()
            if switch_ns - after_ns >= delay_ns:
                return switch_ns, switch.plan, switch.command_jump
            lead_ns, now_ns = delay_ns + 2 * max(0, after_ns - now_ns), after_ns
        raise ValueError(f'the switch could not be planned ahead of the clock in '
                         f'{REPLAN_ATTEMPTS} attempts (last lead {lead_ns * 1e-9:.3f} s)')

    def _check_margin(self, margin):
        """
        Refuse a margin the rest of the plan in force exceeds (``limits``): never strand it.

        A raised margin is for the plans to come; while the plan in force needs more of
        ``u_max`` than it leaves, it is refused with the reason (``~/hold`` first, then
        raise it).
        """
        now_ns = self.get_clock().now().nanoseconds
        active = self._active
        if active is None or now_ns >= active['end_ns']:
            return None
        limit = (1.0 - margin) * self._model.u_max
        peak = remaining_peak(active['plan'].trajectory, (now_ns - active['start_ns']) * 1e-9,
                              HELD_PERIOD_S)
        if peak <= limit:
            return None
        return (f'the plan in force commands up to {peak:.6g} m/s^3 from here, beyond the '
                f'{limit:.6g} this margin leaves: raise it once at rest (or after ~/hold)')
