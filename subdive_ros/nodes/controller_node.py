"""
The controller node: the latched ``plan`` (and the vehicle's depth) in, ``u_ref`` out on a timer.

A thin wrapper of ``control_loop.ControlLoop``, which holds the per-tick logic free of
rclpy (plans in force and pending, feedforward or feedback, depth watchdog, the final
clamp). The node adds what needs ROS: it rebuilds and checks each received plan, takes
plans only from ``trusted_planner`` (``trust.TrustedSubscription``), reads the depth from
``depth_source`` (``control/depth_sources.py``), watches the clock (``clock_guard``) and
reports on ``/diagnostics``. At every tick (``rate_hz``, on the node's clock) it
publishes the command to hold over the coming period and, once a plan is known, the
reference state, also as setpoints (``interfaces.Setpoints``) for a vehicle with a depth
loop of its own. Its topics, parameters and fallbacks are tabled in the README.
"""

import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from . import interfaces as ifc
from .clock_guard import ClockGuard
from .depth_input import declare_depth_source, reading_of, SENSOR_TOPICS
from .parameters import ChangeChecks, declare
from ..control.control_loop import check_depth_timeout, ControlLoop, MODES
from ..control.depth_sources import ReadingRefused
from ..control.limits import LOWER
from ..control.state_estimator import FilterNoise
from ..core.model import DEFAULT_DAMPING_PER_S, DEFAULT_U_MAX, DepthModel
from ..runtime.managed_node import ManagedNode
from ..runtime.node_runtime import run_node
from ..runtime.trust import fully_qualified, PublisherWatch, TrustedSubscription

THROTTLE_S = 5.0
"""Repeated warnings (a stale depth stream, refused readings) are logged this often [s]."""
TIGHTEN_ONLY = ('u_max', 'depth_timeout_s', 'depth_timeout_wall_s')
"""Safety limits that may only be lowered at run time (``limits``)."""


class ControllerNode(ManagedNode):
    """
    Fly the plan in force, one held command per tick, open or closed loop.

    Time is checked, not trusted: when the node's clock jumps back (a restarted plant, or
    two plants driving ``/clock``) the plans are dropped at once, and while ``/clock`` has
    more than one publisher, or for ``clock_watch.CLOCK_SETTLE_S`` after a jump, plans are
    refused. Meanwhile nothing is commanded, so the vehicle's failsafe stops it, as after a
    deactivation: a plan flown on the wrong timeline is worse than none.
    """

    def __init__(self, *, context=None, parameter_overrides=None, namespace=None):
        super().__init__('controller', context=context, namespace=namespace,
                         parameter_overrides=parameter_overrides)
        rate_hz = declare(self, 'rate_hz', 10.0, 'Command rate [Hz]; the period is the hold',
                          0.01, 1000.0, read_only=True)
        damping = declare(self, 'damping_per_s', DEFAULT_DAMPING_PER_S, 'Damping a [1/s]',
                          0.0, 1.0, read_only=True)
        u_max = declare(self, 'u_max', DEFAULT_U_MAX,
                        'Limit of |u| [m/s^3]: plans beyond it are refused, every command '
                        'clamped to it; may be lowered at run time (limits.py: as it is, '
                        'by a stop within it, or refused)', 1e-9, 1e-3)
        mode = declare(self, 'mode', 'feedforward', 'feedforward (open loop) or feedback',
                       read_only=True, constraints='one of ' + ', '.join(MODES))
        depth_timeout_s = declare(self, 'depth_timeout_s', 1.0,
                                  'Simulated s without a depth reading before it is stale',
                                  1e-3, 3600.0)
        wall_timeout_s = declare(self, 'depth_timeout_wall_s', 2.0,
                                 'Wall s (steady clock) without a depth reading before it is '
                                 'stale, also when simulated time has stopped', 1e-3, 3600.0)
        noise_m = declare(self, 'filter_gauge_noise_std_m', 0.05,
                          'Gauge noise the feedback filter assumes [m]', 1e-4, 10.0,
                          read_only=True)
        reading_period_s = declare(
            self, 'depth_period_s', 0.1, "The depth sensor's period [s] (the plant's "
            'publish_period_s): on simulated time a feedback tick at a multiple of it waits '
            'for its reading (at most depth_wait_s wall); 0: no tick waits', 0.0, 3600.0,
            read_only=True)
        self._reading_wait_s = declare(
            self, 'depth_wait_s', 0.25, 'Wall s a feedback tick on simulated time waits for '
            "its depth reading (below the plant's command_wait_s)", 1e-3, 60.0,
            read_only=True)
        period_ns = round(1e9 / rate_hz)
        self._loop_settings = (damping, period_ns, mode, FilterNoise(gauge_noise_std_m=noise_m),
                               round(reading_period_s * 1e9))
        self._loop = self._new_loop(u_max, depth_timeout_s, wall_timeout_s)
        checks = {name: _refusal(lambda value, name=name: check_depth_timeout(value, name))
                  for name in ('depth_timeout_s', 'depth_timeout_wall_s')}
        checks['u_max'] = _refusal(lambda value: self._loop.limit_plan(value))
        ChangeChecks(self, checks, self._apply_changes,
                     tighten_only=dict.fromkeys(TIGHTEN_ONLY, LOWER))
        self._u_pub = self.create_publisher(Float64, ifc.U_REF_TOPIC, ifc.STREAM_QOS)
        self._reference_pub = self.create_publisher(JointTrajectory, ifc.REFERENCE_TOPIC,
                                                    ifc.STREAM_QOS)
        self._in_force_pub = self.create_publisher(JointState, ifc.PLAN_IN_FORCE_TOPIC,
                                                   ifc.LATCHED_QOS)
        self._setpoints = ifc.Setpoints(self, declare(
            self, 'setpoint_frame', 'map', 'frame_id of the setpoint_* messages (ENU, z up)',
            read_only=True))
        self._diag_pub = self.create_publisher(DiagnosticArray, ifc.DIAGNOSTICS_TOPIC,
                                               ifc.DIAGNOSTICS_QOS)
        self._plans = TrustedSubscription(
            self, JointState, ifc.PLAN_TOPIC, ifc.LATCHED_QOS, declare(
                self, 'trusted_planner', 'planner', 'Node whose plans are flown (relative: in '
                'this namespace); a plan published by any other node is refused',
                read_only=True), self._on_plan, self._on_untrusted_plan)
        self._untrusted, self._commanders = 0, {}
        self._watches = [PublisherWatch(self, self._plans.topic),
                         PublisherWatch(self, self.resolve_topic_name(ifc.U_REF_TOPIC))]
        self._source = declare_depth_source(self, period_ns)
        if self._source.kind == 'depth':
            self.create_subscription(Float64, ifc.DEPTH_TOPIC, self._on_depth, ifc.STREAM_QOS)
        else:
            msg_type, topic = SENSOR_TOPICS[self._source.kind]
            self.create_subscription(msg_type, topic, self._on_sensor, ifc.SENSOR_QOS)
        self.create_service(Trigger, ifc.ZERO_DEPTH_SERVICE, self._on_zero_depth)
        self._state, self._refused, self._last_refusal, self._last_u = (
            self.lifecycle_state, 0, '', 0.0)
        self._last_event = ('info', '')
        self._latched = None
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(period_ns * 1e-9, self._on_tick)
        self.create_timer(1.0, self._on_steady_timer, clock=steady)
        self._waiting = None  # the time of a tick waiting for its reading (awaits_reading)
        self._waited_ticks = 0  # ticks that came before their reading and waited for it
        self._reading_timer = self.create_timer(self._reading_wait_s, self._on_reading_overdue,
                                                clock=steady)
        self._reading_timer.cancel()
        self._clock_guard = ClockGuard(self, self._on_clock_events)
        self.start_lifecycle()

    def _new_loop(self, u_max, depth_timeout_s, depth_timeout_wall_s):
        """
        Return a control loop with no plan, of the read-only settings and these limits.

        On the wall clock (``use_sim_time`` false) the feedforward corrects its own late
        ticks (``ControlLoop._realize``); on simulated time the lockstep times every tick.
        """
        damping, period_ns, mode, noise, reading_period_ns = self._loop_settings
        sim_time = self.get_parameter('use_sim_time').value
        return ControlLoop(DepthModel(damping, u_max), period_ns, mode, depth_timeout_s,
                           noise, depth_timeout_wall_s, correct_late_ticks=not sim_time,
                           reading_period_ns=reading_period_ns if sim_time else 0)

    def configure(self):
        """Start from a fresh loop (no plan, filter unset) with the limits in force now."""
        self._loop = self._new_loop(*(self.get_parameter(name).value for name in TIGHTEN_ONLY))
        self._state = 'inactive'
        return f'configured: {self._loop.mode}, u_max {self._loop.u_max:g} m/s^3'

    def activate(self):
        """
        Command from now on: the idle 0 until a plan arrives (plans are taken from now).

        A restarted controller gets the latched plan once discovery delivers it, and flies
        it from ``t - plan start``.
        """
        self._state = 'idle'
        return 'active: commanding (0 until a plan arrives)'

    def deactivate(self):
        """Stop commanding: drop the plans, handing the vehicle over to its failsafe."""
        dropped = self._loop.drop_plans()
        self._state = 'inactive'
        if not dropped:
            return 'inactive: nothing commanded'
        self._last_event = ('warn', 'deactivated mid-maneuver: plan dropped, nothing '
                            "commanded (handed over to the vehicle's failsafe, which stops "
                            'it after its command timeout)')
        self.get_logger().warning(self._last_event[1])
        return 'inactive: plan dropped, nothing commanded'

    def cleanup(self):
        """Forget the loop's state; ``configure`` makes a new one."""
        self._loop.drop_plans()
        self._state = 'unconfigured'
        return 'unconfigured'

    def lifecycle_changed(self):
        """Report the new lifecycle state on ``/diagnostics`` at once."""
        self._publish_diagnostics()

    def _on_plan(self, msg):
        """
        Take a checked plan into force (or pending), or refuse it and keep the plan in force.

        A plan stamped later than the one in force is pending until its start (a replan's
        switch time); a newer plan replaces a pending one. Refused: a malformed plan, one
        whose exact ``max |u|`` exceeds ``u_max``, one that would make the reference jump
        while the plan in force runs (it does not start from its reference state at the new
        start, e.g. from a planner that lost track), and a switch that arrives after its
        start, so that a late plan is never flown from its middle.
        """
        if not self.active:
            self._refused += 1
            self._last_refusal = (f'plan refused: the controller is {self.lifecycle_state} '
                                  '(plans are taken only when active)')
            self.get_logger().error(self._last_refusal)
            self._publish_diagnostics()
            return
        self._report(self._judge_clock())
        try:
            fields, start_ns = ifc.msg_to_plan_fields(msg)
            outcome = self._loop.offer_plan(fields, start_ns)
        except (ValueError, KeyError, TypeError, OverflowError) as error:
            self._refused += 1
            self._last_refusal = f'plan refused: {error}'
            self.get_logger().error(f'{self._last_refusal} (keeping the plan in force)')
            self._publish_diagnostics()
            return
        self._last_refusal = ''
        scheduled = self._loop.active if outcome == 'in force' else self._loop.pending
        self.get_logger().info(f'plan {outcome}: t_f={scheduled.trajectory.duration_s:.3f} s, '
                               f'start t={scheduled.start_ns * 1e-9:.3f} s, '
                               f'method {scheduled.plan.method}')
        warning = self._loop.plan_warning(scheduled)
        if warning:
            self.get_logger().warning(warning)
        self._latch_plan_in_force()
        self._publish_diagnostics()

    def _latch_plan_in_force(self):
        """
        Publish the plan in force on ``plan_in_force`` if it changed since last time.

        A switch is a change too: the latched copy is where a restarted planner learns the
        plan in force.
        """
        active = self._loop.active
        if active is not None and active is not self._latched:
            self._latched = active
            self._in_force_pub.publish(ifc.plan_to_msg(active.fields,
                                                       Time(nanoseconds=active.start_ns)))

    def _on_depth(self, msg, info):
        """Pass a gauge reading to the loop (when active); log (throttled) one it refuses."""
        if not self.active:
            return
        reason = self._loop.on_depth(msg.data, self.get_clock().now().nanoseconds,
                                     time.monotonic(), sent_ns=info['source_timestamp'])
        if reason is not None:
            self.get_logger().error(reason, throttle_duration_sec=THROTTLE_S)
        self._reading_came()

    def _on_sensor(self, msg, info):
        """Convert and check a stamped pressure or odometry reading, then pass it on."""
        if not self.active:
            return
        now_ns = self.get_clock().now().nanoseconds
        try:
            reading = reading_of(self._source, msg, now_ns)
            reason = self._loop.on_depth(reading.depth_m, now_ns, time.monotonic(),
                                         reading.stamp_ns, reading.noise_std_m,
                                         info['source_timestamp'])
        except ReadingRefused as error:
            reason = str(error)
        if reason is not None:
            self.get_logger().error(reason, throttle_duration_sec=THROTTLE_S)
        self._reading_came()

    def _on_zero_depth(self, request, response):
        """Take the last pressure reading as the surface; answer what was done, or why not."""
        try:
            response.message = self._source.zero_depth()
            response.success = True
            self.get_logger().info(response.message)
        except ReadingRefused as error:
            response.success, response.message = False, f'zero_depth refused: {error}'
            self.get_logger().error(response.message)
        self._publish_diagnostics()
        return response

    def _on_clock_events(self, events, backward):
        """Report what the clock guard saw; on a backward jump, drop the plans at once."""
        if backward:
            events = events + self._loop.halt(self._clock_guard.watch.last_jump)
        self._report(events)

    def _judge_clock(self):
        """Halt the loop (no plan, 0) while the clock is distrusted; resume once it is not."""
        fault = self._clock_guard.fault()
        if fault is None:
            self._loop.resume()
            return []
        return self._loop.halt(fault)

    def _on_tick(self):
        """
        Tick now, or, if its depth reading has not come yet, once it comes.

        A tick still waiting is dropped: the clock moved on without its answer. On
        simulated time DDS may deliver ``/clock`` before the reading of that tick, so a
        feedback tick waits for it, at most ``depth_wait_s`` wall
        (``ControlLoop.awaits_reading``).
        """
        self._waiting = None
        self._reading_timer.cancel()
        if not self.active:
            return
        now = self.get_clock().now()
        self._report(self._judge_clock())
        if self._loop.awaits_reading(now.nanoseconds):
            self._waited_ticks += 1
            self._waiting = (now, time.monotonic())
            self._reading_timer.reset()
            return
        self._tick(now)

    def _reading_came(self):
        """Run the tick that waits for its reading if this one (used or refused) was it."""
        if self._waiting is not None and not self._loop.awaits_reading(
                self._waiting[0].nanoseconds):
            self._run_waiting([])

    def _on_reading_overdue(self):
        """Run the waiting tick without its reading: ``depth_wait_s`` has passed."""
        if self._waiting is None:
            self._reading_timer.cancel()
            return
        now, since_s = self._waiting
        self._run_waiting(self._loop.reading_overdue(now.nanoseconds,
                                                     time.monotonic() - since_s))

    def _run_waiting(self, events):
        """Stop the wait, report ``events`` and run the tick that waited (if still active)."""
        self._reading_timer.cancel()
        (now, _), self._waiting = self._waiting, None
        self._report(events)
        if self.active:
            self._tick(now)

    def _tick(self, now):
        """
        Publish the command held over the coming period and the reference ``now``.

        The command goes out first, its issue time told to the loop: everything else of
        the tick waits until the vehicle has it.
        """
        result = self._loop.tick(now.nanoseconds, time.monotonic())
        if result.phase == 'halted':  # handed over to the vehicle's failsafe
            self._state = result.phase
            self._report(result.events)
            return
        self._loop.issued(self.get_clock().now().nanoseconds, time.time_ns())
        self._u_pub.publish(Float64(data=result.u))
        self._latch_plan_in_force()
        if result.phase != self._state:
            self._state = result.phase
            self.get_logger().info(f'maneuver {result.phase} at t={now.nanoseconds * 1e-9:.3f} s')
        if result.reference is not None:
            self._reference_pub.publish(ifc.state_to_msg(now, result.reference, result.u,
                                                         result.since_start_s))
            self._setpoints.publish(now, result.reference)
        self._last_u = result.u
        if not self._report(result.events) and self._loop.depth_stale:
            self.get_logger().warning(f'depth stream stale for {self._loop.depth_ages()}',
                                      throttle_duration_sec=THROTTLE_S)

    def _on_steady_timer(self):
        """Judge the depth age on the wall clock (sim time may have stopped); report."""
        self._watch_commanders()
        if not (self.active and self._report(self._loop.watch_wall(time.monotonic()))):
            self._publish_diagnostics()

    def _on_untrusted_plan(self, msg, source, reason):
        """Refuse a plan that its trusted planner did not publish; keep the plan in force."""
        self._refused, self._untrusted = self._refused + 1, self._untrusted + 1
        self._last_refusal = f'plan from {source} refused: {reason}'
        self.get_logger().error(f'{self._last_refusal} (keeping the plan in force)')
        self._publish_diagnostics()

    def _watch_commanders(self):
        """Find (and log once per change) other nodes on ``plan`` or ``u_ref`` than ours."""
        plans, commands = self._watches
        found = {plans.topic: plans.others({self._plans.trusted}),
                 commands.topic: commands.others({fully_qualified(self.get_namespace(),
                                                                  self.get_name())})}
        found = {topic: nodes for topic, nodes in found.items() if nodes}
        if found != self._commanders:
            self._commanders = found
            for topic, nodes in found.items():
                self.get_logger().error(f'a second commander on {topic}: {", ".join(nodes)}')

    def _security_status(self, level, message, values):
        """Add untrusted plans and second commanders (both ERROR) to a health report."""
        values.update({'untrusted_plans': self._untrusted,
                       'trusted_planner': self._plans.trusted,
                       'second_commanders': '; '.join(
                           f'{topic}: {", ".join(nodes)}'
                           for topic, nodes in self._commanders.items())})
        if self._commanders:
            message += f'; second commander on {values["second_commanders"]}'
        if self._commanders or self._last_refusal.startswith('plan from '):
            level = ifc.LEVEL_ERROR
        return level, message

    def _report(self, events):
        """Log the loop's events and publish diagnostics if there are any; return whether."""
        for level, text in events:
            self._last_event = (level, text)
            if level == 'error':  # one call site per severity (rclpy requires it)
                self.get_logger().error(text)
            elif level == 'warn':
                self.get_logger().warning(text)
            else:
                self.get_logger().info(text)
        if events:
            self._publish_diagnostics()
        return bool(events)

    def _publish_diagnostics(self):
        """Report the state, the plans in force and pending, the depth stream, refusals."""
        loop = self._loop
        level = ifc.LEVEL_WARN if self._last_refusal else ifc.LEVEL_OK
        message = self._state
        if loop.depth_stale:
            level = max(level, ifc.LEVEL_ERROR if loop.feedback else ifc.LEVEL_WARN)
            message += f'; depth stale for {loop.depth_ages()}'
        if loop.active is not None and loop.active.trajectory.max_abs_u > loop.u_max:
            level = ifc.LEVEL_ERROR
        if loop.halted is not None:
            level = ifc.LEVEL_ERROR
            message += (f'; clock distrusted ({loop.halted}): no plan, nothing commanded '
                        "(handed over to the vehicle's failsafe)")
        values = {'state': self._state, 'refused_plans': self._refused,
                  'last_refusal': self._last_refusal, 'last_u': self._last_u,
                  'u_max': loop.u_max, 'period_s': loop.period_s,
                  'last_event': self._last_event[1],
                  'ticks_waited_for_reading': self._waited_ticks,
                  'fallback': self._fallback()}
        values.update(loop.status())
        values.update(self._source.status())
        values.update(self._clock_guard.status())
        values['lifecycle_state'] = self.lifecycle_state
        if loop.active is not None:
            values.update({'t_f_s': loop.active.trajectory.duration_s,
                           'plan_max_abs_u': loop.active.trajectory.max_abs_u})
            message += f': plan t_f={loop.active.trajectory.duration_s:.3f} s'
        if loop.pending is not None:
            message += f'; pending plan from t={loop.pending.start_ns * 1e-9:.3f} s'
        if self._last_refusal:
            message += f'; {self._last_refusal}'
        level, message = self._security_status(level, message, values)
        self._diag_pub.publish(ifc.diagnostics_to_msg(self.get_clock().now(), self.get_name(),
                                                      level, message, values,
                                                      self.get_fully_qualified_name()))

    def _fallback(self):
        """Return which fallback is in effect: 'none', a handover or the feedforward."""
        if not self.active:
            return f'vehicle failsafe: the controller is {self.lifecycle_state}, nothing commanded'
        if self._loop.halted is not None:
            return 'vehicle failsafe: the clock is distrusted, nothing commanded'
        if self._loop.feedback and self._loop.depth_stale:
            return 'feedforward: depth stale, the plan flown open loop (it ends at rest)'
        return 'none'

    def _apply_changes(self, values):
        """
        Take a new ``u_max``, ``depth_timeout_s`` or ``depth_timeout_wall_s`` into use.

        A lower ``u_max`` is taken by ``ControlLoop.lower_u_max`` (checked already): as it
        is, or through a stop within it that starts at the next tick.
        """
        for name in ('depth_timeout_s', 'depth_timeout_wall_s'):
            if name in values:
                setattr(self._loop, name, values[name])
        if 'u_max' in values:
            self._report(self._loop.lower_u_max(values['u_max']))
            self._latch_plan_in_force()

    def destroy_node(self):
        """Destroy the plan subscription, then the node."""
        self._plans.destroy()
        return super().destroy_node()


def _refusal(check):
    """Turn a check that raises ``ValueError`` into a ``ChangeChecks`` check."""
    def refusal(value):
        try:
            check(value)
        except ValueError as error:
            return str(error)
        return None
    return refusal


def main(args=None):
    """Run the controller node until Ctrl-C or SIGTERM; return the exit status."""
    return run_node(ControllerNode, args)
