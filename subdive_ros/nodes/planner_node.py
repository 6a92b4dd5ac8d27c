"""
The planner node: ``initial_depth`` / ``target_depth`` requests in, a latched ``plan`` out.

``initial_depth`` plans a maneuver from rest there to the surface (``plan_maneuver`` with
``method``). ``target_depth`` plans from the vehicle's last state with no maneuver in
force, and during one replans (``planner.replan``) from the reference of the plan in
force at the switch, ``now + start_delay_s``, stamped with its own start so that
``u_ref`` stays continuous; ``~/hold`` and ``~/surface`` plan the same way to rest or to
the surface. Every plan keeps ``|u| <= (1 - margin) u_max``: the rest is left to the
feedback. Plans are published latched, so a controller started later still gets the plan
in force. Refusals change nothing: they are counted, logged (throttled) and reported on
``/diagnostics``. The topics, services and parameters are tabled in the README.
"""

import collections
import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.time import Time
from rosgraph_msgs.msg import Clock as ClockMsg
import scipy.optimize  # noqa: F401 -- the searches' solvers: loaded at start, not in a plan
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from . import interfaces as ifc
from .clock_guard import ClockGuard
from .depth_input import declare_depth_source, reading_of, SENSOR_TOPICS
from .parameters import ChangeChecks, declare
from .planner_services import PlannerServices
from ..control.depth_sources import ReadingRefused
from ..control.limits import HIGHER, LOWER
from ..control.request_queue import DepthRequest
from ..control.request_queue import INITIAL_DEPTH, RequestQueue, StartupGrace, TARGET_DEPTH
from ..core.fitted_laws import load_laws
from ..core.model import DEFAULT_DAMPING_PER_S, DEFAULT_U_MAX, DepthModel
from ..core.plan import METHODS, plan_from_fields
from ..core.planner import plan_maneuver, plan_to_rest, plan_to_surface, replan
from ..core.search import ManeuverRequest
from ..runtime.managed_node import ManagedNode
from ..runtime.node_runtime import LatestMessage, run_node
from ..runtime.trust import TrustedSubscription

LOG_THROTTLE_S = 1.0
"""At most one refusal line per this many seconds in the log (all are counted)."""
TIGHTEN_ONLY = {'max_operating_depth_m': LOWER, 'margin': HIGHER, 'max_state_age_s': LOWER}
"""Safety limits and their safer direction: the other way is refused at run time."""
SENSOR_AHEAD_S = 1.0
"""
How far ahead of the planner's clock a sensor reading may be stamped [s].

The planner is not in the plant's lockstep: its clock may lag the plant's by a few ticks
when it reads the newest reading (it reads it when it plans); further ahead is a sensor on
another clock, refused.
"""


class PlannerNode(PlannerServices, ManagedNode):
    """
    Plan (or replan) a maneuver for each accepted depth request.

    ``initial_depth`` is refused while a maneuver is in force (from its publication until
    its start + duration), one learnt after a restart included: the vehicle is not at rest
    there, and ``target_depth`` changes course. The plan in force is learnt from the
    latched ``plan`` or the controller's ``plan_in_force``, which outlives this process.
    A backward jump of the clock forgets it; requests are refused while the clock is
    ambiguous (``clock_guard``).

    Start-up: requests are kept, not planned, and nothing is reported until a plan in force
    has been learnt or ``startup_grace_s`` (steady clock) has passed, whichever is first,
    so that the first report and the first plan of a restarted planner know the maneuver
    under way. The first report with the clock running comes as soon as it runs, not at
    the next 1 Hz report: a runner waits on it.
    """

    def __init__(self, *, context=None, parameter_overrides=None, namespace=None):
        super().__init__('planner', context=context, namespace=namespace,
                         parameter_overrides=parameter_overrides)
        self._method = declare(self, 'method', 'fitted', 'Planning method',
                               constraints='one of ' + ', '.join(METHODS))
        self._laws_file = declare(self, 'laws_file', '',
                                  'Fitted-laws YAML file; empty: the installed default')
        self._model = DepthModel(
            declare(self, 'damping_per_s', DEFAULT_DAMPING_PER_S, 'Damping a [1/s]', 0.0, 1.0,
                    read_only=True),
            declare(self, 'u_max', DEFAULT_U_MAX, 'Limit of |u| [m/s^3]', 1e-9, 1e-3,
                    read_only=True))
        self._p = {name: declare(self, name, default, text, low, high) for name, default, text,
                   low, high in (
            ('max_operating_depth_m', 1500.0, 'Deepest accepted depth [m]', 1.0, 11000.0),
            ('start_delay_s', 0.5, 'Plan start (or switch) after the request [s]', 0.0, 60.0),
            ('margin', 0.0, 'Fraction of u_max plans leave to feedback [-]', 0.0, 0.9),
            ('request_period_s', 0.05, 'At most one request planned per period [s, steady]',
             1e-3, 10.0),
            ('max_state_age_s', 5.0, 'Oldest vehicle state a target_depth plans from [s]',
             1e-3, 3600.0))}
        self._grace = StartupGrace(declare(
            self, 'startup_grace_s', 1.0, 'Wall s a starting planner waits to learn the plan '
            'in force before it plans or reports (0: none)', 0.0, 60.0, read_only=True),
            time.monotonic())
        self._laws = load_laws(self._laws_file) if self._laws_file else _default_laws()
        if self._check_method(self._method) is not None:
            raise ValueError(f'method: {self._check_method(self._method)}')
        ChangeChecks(self, {'method': self._check_method, 'laws_file': self._check_laws,
                            'margin': self._check_margin},
                     self._apply_changes, tighten_only=TIGHTEN_ONLY)
        self._queue = RequestQueue()
        self._active = None  # the plan in force: dict of plan, fields, start_ns, end_ns, note
        self._own = collections.deque(maxlen=16)  # (start_ns, duration) of plans published
        self._state = None  # ((depth, velocity, acceleration), stamp_ns) last received
        self._bad_states = 0
        self._dirty, self._next_log, self._clock_running = False, 0.0, False
        self._plan_pub = self.create_publisher(JointState, ifc.PLAN_TOPIC, ifc.LATCHED_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, ifc.DIAGNOSTICS_TOPIC,
                                               ifc.DIAGNOSTICS_QOS)
        self._operator = declare(self, 'trusted_operator', '', 'Node whose initial_depth and '
                                 'target_depth requests are taken (relative: in this '
                                 'namespace); empty: from any node', read_only=True)
        self._trusted_inputs, self._untrusted, self._last_untrusted = [], 0, None
        for kind, topic in ((INITIAL_DEPTH, ifc.INITIAL_DEPTH_TOPIC),
                            (TARGET_DEPTH, ifc.TARGET_DEPTH_TOPIC)):
            if self._operator:
                self._subscribe_trusted(kind, topic)
                continue
            self.create_subscription(Float64, topic, lambda msg, kind=kind: self._on_request(
                kind, msg.data), ifc.COMMAND_QOS, event_callbacks=SubscriptionEventCallbacks())
        self._source = declare_depth_source(self, round(SENSOR_AHEAD_S * 1e9))
        msg_type, self._state_topic = SENSOR_TOPICS.get(
            self._source.kind, (JointTrajectory, ifc.STATE_TOPIC))
        self._state_reader = LatestMessage(self, msg_type, self._state_topic,
                                           ifc.STREAM_QOS if self._source.kind == 'depth'
                                           else ifc.SENSOR_QOS, 'state_reader')
        for topic in (ifc.PLAN_TOPIC, ifc.PLAN_IN_FORCE_TOPIC):
            self.create_subscription(JointState, topic, lambda msg, topic=topic:
                                     self._on_plan_seen(msg, topic), ifc.LATCHED_QOS)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._request_timer = self.create_timer(self._p['request_period_s'], self._process,
                                                clock=self._steady)
        self.create_timer(1.0, self._publish_diagnostics, clock=self._steady)
        self._clock_reader = LatestMessage(self, ClockMsg, ifc.CLOCK_TOPIC, ifc.CLOCK_QOS,
                                           'clock_reader')
        self._clock_seen_ns = 0
        self._clock_guard = ClockGuard(self, self._on_clock_events)
        self._last_service = ''
        self.create_service(Trigger, ifc.HOLD_SERVICE, lambda request, response: self._serve(
            response, 'hold', plan_to_rest))
        self.create_service(Trigger, ifc.SURFACE_SERVICE, lambda request, response: self._serve(
            response, 'surface', plan_to_surface))
        self.start_lifecycle()

    def configure(self):
        """Say how plans will be made (the parameters are in use as they are set)."""
        return (f'configured: method {self._method}, margin {self._p["margin"]:g}, '
                f'fitted laws {"loaded" if self._laws is not None else "none"}')

    def activate(self):
        """Take requests from now on."""
        return 'active: taking initial_depth, target_depth, ~/hold and ~/surface'

    def deactivate(self):
        """Refuse the requests not yet planned; publish no plan until active again."""
        while (request := self._queue.take()) is not None:
            self._log_refusal(self._queue.refuse(request, 'the planner was deactivated'))
        return 'inactive: requests refused, no plan published'

    def lifecycle_changed(self):
        """Report the new lifecycle state on ``/diagnostics`` at once."""
        self._dirty = True
        self._publish_diagnostics()

    def _subscribe_trusted(self, kind, topic):
        """Take requests of ``kind`` only from ``trusted_operator``; refuse everyone else's."""
        def refused(msg, source, reason):
            self._untrusted += 1
            self._last_untrusted = self._queue.refuse(DepthRequest(kind, msg.data),
                                                      f'from {source}: {reason}')
            self._log_refusal(self._last_untrusted)
            self._dirty = True
        self._trusted_inputs.append(TrustedSubscription(
            self, Float64, topic, ifc.COMMAND_QOS, self._operator,
            lambda msg: self._on_request(kind, msg.data), refused))

    def _on_request(self, kind, depth):
        """
        Check a request cheaply and keep it for the timer, or refuse it.

        Only the latest valid request per topic is kept (``request_queue``), and a
        steady-clock timer plans at most one every ``request_period_s``: a storm of
        requests costs a check each, not a plan each.
        """
        if not self.active:
            self._log_refusal(self._queue.refuse(DepthRequest(kind, depth), self._inactive()))
            self._dirty = True
            return
        reason = self._queue.offer(kind, depth, self._p['max_operating_depth_m'])
        if reason is not None:
            self._log_refusal(reason)
        self._dirty = True

    def _inactive(self):
        """Return why a request is refused while the planner is not active."""
        return (f'the planner is {self.lifecycle_state} (requests are taken only when '
                'active)')

    def _read_state(self):
        """
        Keep the vehicle's newest valid state (depth, velocity, acceleration), its stamp.

        It is read when planning and reporting, not at each message; a ``target_depth`` is
        refused when there is none or it is older than ``max_state_age_s``.
        """
        msg = self._state_reader.take()
        if msg is None:
            return
        if self._source.kind != 'depth':
            return self._read_sensor(msg)
        try:
            state, _ = ifc.msg_to_state(msg)
            state = tuple(float(x) for x in state)
        except (IndexError, TypeError, ValueError):
            state = (math.nan,)
        if all(math.isfinite(x) for x in state):
            self._state = (state, ifc.stamp_to_ns(msg.header.stamp))
        else:
            self._bad_states += 1

    def _read_sensor(self, msg):
        """
        Keep the vehicle's state from a pressure or odometry reading, or count it refused.

        Pressure gives the depth alone and odometry no acceleration: the missing ones are
        taken as 0, i.e. the vehicle at rest, which it is between maneuvers (the controller
        holds the last target); during a maneuver the planner replans from the plan in
        force, not from the sensor.
        """
        try:
            reading = reading_of(self._source, msg, self.get_clock().now().nanoseconds)
        except ReadingRefused:
            self._bad_states += 1
            return
        self._state = ((reading.depth_m, reading.velocity_mps or 0.0, 0.0), reading.stamp_ns)

    def _process(self):
        """Plan the pending request, if any (at most one per period)."""
        if self._grace.update(time.monotonic()):
            self._publish_diagnostics()
        if not self._grace.over:
            return
        if not self._clock_running and self.get_clock().now().nanoseconds > 0:
            self._clock_running = True  # ready to plan: say so now, not at the next report
            self._publish_diagnostics()
        request = self._queue.take()
        if request is None:
            if self._dirty:
                self._publish_diagnostics()
            return
        now = self.get_clock().now()
        try:
            start_ns, plan, jump = self._plan_for(request, now.nanoseconds)
        except (ValueError, ImportError) as error:  # incl. NoAdmissibleProfile
            self._log_refusal(self._queue.refuse(request, str(error)))
            self._publish_diagnostics()
            return
        self._queue.note_planned()
        self._publish_plan(start_ns, plan, jump, request.describe())

    def _publish_plan(self, start_ns, plan, jump, what):
        """Publish a plan (latched), take it as the plan in force, log and report it."""
        fields = plan.to_fields()
        self._own.append((start_ns, plan.trajectory.duration_s))
        self._plan_pub.publish(ifc.plan_to_msg(fields, Time(nanoseconds=start_ns)))
        self._note_plan(plan, fields, start_ns, plan.note, jump)
        self.get_logger().info(
            f'plan for {what}: from {fields["start_depth"]:g} m, '
            f'{plan.trajectory.duration_s:.3f} s, method {plan.method} ({plan.note}), '
            f'starts at t={start_ns * 1e-9:.3f} s')
        self._publish_diagnostics()

    def _plan_for(self, request, now_ns):
        """Return ``(start_ns, plan, command_jump)`` for a request, or raise with the reason."""
        self._check_clock(now_ns)
        delay_ns = round(self._p['start_delay_s'] * 1e9)
        limit = (1.0 - self._p['margin']) * self._model.u_max
        active = self._active if self._active and now_ns < self._active['end_ns'] else None
        if request.kind == INITIAL_DEPTH:
            if active is not None:
                raise ValueError(f'a maneuver is in force until t={active["end_ns"] * 1e-9:.3f}'
                                 ' s (the vehicle is not at rest there; use target_depth)')
            plan = plan_maneuver(ManeuverRequest(request.depth_m, model=self._model,
                                                 u_limit=limit), self._method, self._laws)
            return self._sim_now_ns() + delay_ns, plan, 0.0
        if active is not None:
            return self._replan_ahead(active, lambda trajectory, since_s: replan(
                trajectory, since_s, request.depth_m, limit, self._method), now_ns, delay_ns)
        self._read_state()
        if self._state is None:
            raise ValueError(f'no vehicle state received yet on {self._state_topic}')
        (depth, velocity, acceleration), stamp_ns = self._state
        if now_ns - stamp_ns > self._p['max_state_age_s'] * 1e9:
            raise ValueError(f'the vehicle state is {(now_ns - stamp_ns) * 1e-9:.3f} s old '
                             f'(max_state_age_s = {self._p["max_state_age_s"]:g} s)')
        plan = plan_maneuver(ManeuverRequest(depth, request.depth_m, velocity, acceleration,
                                             model=self._model, u_limit=limit),
                             self._method, self._laws)
        return self._sim_now_ns() + delay_ns, plan, 0.0

    def _check_clock(self, now_ns):
        """Raise ``ValueError`` unless the clock runs and is not ambiguous."""
        if now_ns == 0:
            raise ValueError('the clock has not started (no /clock received yet with '
                             'use_sim_time)')
        fault = self._clock_guard.fault()
        if fault is not None:
            raise ValueError(f'the clock is ambiguous ({fault})')

    def _sim_now_ns(self):
        """Return the node's time now [ns], on simulated time the newest ``/clock`` received."""
        msg = self._clock_reader.take()
        if msg is not None:
            self._clock_seen_ns = max(self._clock_seen_ns, ifc.stamp_to_ns(msg.clock))
        now_ns = self.get_clock().now().nanoseconds
        if not self.get_parameter('use_sim_time').value:
            return now_ns
        return max(now_ns, self._clock_seen_ns)

    def _on_clock_events(self, events, backward):
        """Report what the clock guard saw; a backward jump forgets the plan in force."""
        if backward and self._active is not None:
            self._active = None
            events = events + [('error', 'plan in force forgotten: its times are on a '
                                         'clock that jumped back')]
        for level, text in events:
            if level == 'error':
                self.get_logger().error(text)
            else:
                self.get_logger().info(text)
        if events:
            self._publish_diagnostics()

    def _on_plan_seen(self, msg, topic):
        """Learn a plan in force published by someone else (on ``plan`` or ``plan_in_force``)."""
        try:
            fields, start_ns = ifc.msg_to_plan_fields(msg)
            plan = plan_from_fields(fields, self._model)
        except (ValueError, KeyError, IndexError, OverflowError):
            return  # the controller refuses it too: it is not in force
        if ((start_ns, plan.trajectory.duration_s) not in self._own
                and (self._active is None or start_ns >= self._active['start_ns'])):
            self._note_plan(plan, fields, start_ns, f'learnt from the {topic} topic', 0.0)
        if self._grace.update(time.monotonic(), plan_seen=True):
            self._publish_diagnostics()

    def _note_plan(self, plan, fields, start_ns, note, jump):
        """Remember the plan in force for replans, refusals and diagnostics."""
        self._active = {'plan': plan, 'fields': fields, 'start_ns': start_ns, 'note': note,
                        'jump': jump,
                        'end_ns': start_ns + round(plan.trajectory.duration_s * 1e9)}

    def _log_refusal(self, text):
        """
        Log a refusal, at most once per ``LOG_THROTTLE_S`` (all are counted).

        The logger's own throttle inspects the caller's frame (~1 ms a call): a storm is
        first gated here on the monotonic clock, at the cost of a float comparison.
        """
        now = time.monotonic()
        if now >= self._next_log:
            self._next_log = now + LOG_THROTTLE_S
            self.get_logger().error(f'{text} ({self._queue.refused} refused so far)',
                                    throttle_duration_sec=LOG_THROTTLE_S)

    def _publish_diagnostics(self):
        """Report the plan in force, the requests and the last refusal (after the grace)."""
        if not self._grace.over:
            return
        self._dirty = False
        self._read_state()
        queue, active = self._queue, self._active
        values = {}
        if active is not None:
            fields = active['fields']
            values = {'plan_start_s': active['start_ns'] * 1e-9,
                      'plan_t_f_s': active['plan'].trajectory.duration_s,
                      'plan_method': active['plan'].method, 'plan_note': active['note'],
                      'plan_start_depth_m': fields['start_depth'],
                      'plan_target_depth_m': fields['target_depth'],
                      'plan_max_abs_u': fields['max_abs_u'], 'plan_u_limit': fields['u_limit'],
                      'plan_command_jump': active['jump']}
            values.update({f'plan_{key}': fields[key] for key in ('k', 'n_knots')
                           if key in fields})
        values.update(queue.counts())
        values.update({'rejected_inputs': queue.refused, 'last_rejection': queue.last_refusal,
                       'rejected_states': self._bad_states, 'method': self._method,
                       'margin': self._p['margin'],
                       'u_limit': (1.0 - self._p['margin']) * self._model.u_max,
                       'fitted_laws': 'loaded' if self._laws is not None else 'none',
                       'clock': 'running' if self._clock_running else 'waiting for /clock'})
        values.update(self._source.status())
        values['last_service'] = self._last_service
        if self._state is not None:
            values['state_age_s'] = (self.get_clock().now().nanoseconds
                                     - self._state[1]) * 1e-9
        level = ifc.LEVEL_WARN if queue.last_was_refused else ifc.LEVEL_OK
        values.update({'untrusted_inputs': self._untrusted, 'trusted_operator': self._operator})
        if queue.last_was_refused and queue.last_refusal == self._last_untrusted:
            level = ifc.LEVEL_ERROR  # a stranger commanding: worse than a bad number
        message = queue.last_refusal if queue.last_was_refused else (
            f'plan in force: {values["plan_t_f_s"]:.3f} s ({values["plan_method"]})'
            if active else 'waiting for initial_depth or target_depth')
        values.update(self._clock_guard.status())
        values['lifecycle_state'] = self.lifecycle_state
        if not self.active:
            message = f'{self.lifecycle_state}: requests refused, no plan published'
        fault = self._clock_guard.fault()
        if fault is not None:
            level, message = ifc.LEVEL_ERROR, f'clock ambiguous ({fault}): requests refused'
        self._diag_pub.publish(ifc.diagnostics_to_msg(self.get_clock().now(), self.get_name(),
                                                      level, message, values,
                                                      self.get_fully_qualified_name()))

    def _check_method(self, method):
        """Refuse an unknown method or one this build lacks."""
        if method not in METHODS:
            return f'unknown method {method!r}; choose one of {", ".join(METHODS)}'
        return None

    def _check_laws(self, path):
        """Refuse a laws file that does not load; keep it for ``_apply_changes``."""
        try:
            self._pending_laws = load_laws(path) if path else _default_laws()
        except (OSError, ValueError) as error:
            return f'cannot load fitted laws: {error}'
        return None

    def _apply_changes(self, values):
        """Take accepted values into use (a new request period restarts its timer)."""
        self._method = values.get('method', self._method)
        if 'laws_file' in values:
            self._laws_file, self._laws = values['laws_file'], self._pending_laws
        self._p.update({name: value for name, value in values.items() if name in self._p})
        if 'request_period_s' in values:
            self.destroy_timer(self._request_timer)
            self._request_timer = self.create_timer(values['request_period_s'], self._process,
                                                    clock=self._steady)

    def destroy_node(self):
        """Destroy the state reader and the trusted inputs, then the node."""
        self._state_reader.destroy()
        for subscription in self._trusted_inputs:
            subscription.destroy()
        return super().destroy_node()


def _default_laws():
    """Load the installed fitted laws, or ``None`` (the planner then searches)."""
    try:
        return load_laws()
    except (OSError, ValueError):
        return None


def main(args=None):
    """Run the planner node until Ctrl-C or SIGTERM; return the exit status."""
    return run_node(PlannerNode, args)


if __name__ == '__main__':
    main()
