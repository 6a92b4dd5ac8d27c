"""
The planner node: an ``initial_depth`` request in, a latched ``plan`` out.

On each valid ``initial_depth`` (std_msgs/Float64, m, positive down) it plans a maneuver
from rest there to the surface with ``plan_maneuver`` and publishes it latched, stamped
with its start time ``now + start_delay_s`` so that it reaches the controller first.
One maneuver at a time: a request while a plan is in force (from its publication until
its start + ``t_f``, also one learnt from the latched topic after a restart) is refused,
as is a depth that is not finite, <= 0 or beyond ``max_operating_depth_m``. Refusals are
logged and reported on ``/diagnostics``; nothing is published for them.
"""

import importlib.util
import math

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from .fitted_laws import load_laws
from .interfaces import (COMMAND_QOS, DIAGNOSTICS_QOS, diagnostics_to_msg,
                         DIAGNOSTICS_TOPIC, INITIAL_DEPTH_TOPIC, LATCHED_QOS, LEVEL_OK,
                         LEVEL_WARN, msg_to_plan_fields, plan_duration_s, plan_to_msg,
                         PLAN_TOPIC)
from .model import DEFAULT_DAMPING_PER_S, DEFAULT_U_MAX, DepthModel
from .node_runtime import ChangeChecks, declare, run_node
from .plan import METHODS
from .planner import plan_maneuver
from .search import ManeuverRequest, NoAdmissibleProfile


class PlannerNode(Node):
    """Plan a surfacing maneuver for each accepted ``initial_depth`` request."""

    def __init__(self, *, context=None, parameter_overrides=None, namespace=None):
        super().__init__('planner', context=context, namespace=namespace,
                         parameter_overrides=parameter_overrides)
        self._method = declare(self, 'method', 'fitted', 'Planning method',
                               constraints='one of ' + ', '.join(METHODS))
        self._laws_file = declare(self, 'laws_file', '',
                                  'Fitted-laws YAML file; empty: the installed default')
        model = DepthModel(
            declare(self, 'damping_per_s', DEFAULT_DAMPING_PER_S, 'Damping a [1/s]', 0.0, 1.0,
                    read_only=True),
            declare(self, 'u_max', DEFAULT_U_MAX, 'Limit of |u| [m/s^3]', 1e-9, 1e-3,
                    read_only=True))
        self._model = model
        self._max_depth_m = declare(self, 'max_operating_depth_m', 1500.0,
                                    'Deepest accepted initial depth [m]', 1.0, 11000.0)
        self._start_delay_s = declare(self, 'start_delay_s', 0.5,
                                      'Plan start after the request [s]', 0.0, 60.0)
        self._laws = load_laws(self._laws_file) if self._laws_file else _default_laws()
        if self._check_method(self._method) is not None:
            raise ValueError(f'method: {self._check_method(self._method)}')
        ChangeChecks(self, {'method': self._check_method, 'laws_file': self._check_laws},
                     self._apply_changes)
        self._plan_pub = self.create_publisher(JointState, PLAN_TOPIC, LATCHED_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                               DIAGNOSTICS_QOS)
        self.create_subscription(Float64, INITIAL_DEPTH_TOPIC, self._on_request, COMMAND_QOS)
        self.create_subscription(JointState, PLAN_TOPIC, self._on_plan_seen, LATCHED_QOS)
        self._in_force = {}
        self._in_force_end_ns = 0
        self._rejected = 0
        self._last_rejection = ''
        self.create_timer(1.0, self._publish_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _on_request(self, msg):
        """Plan from rest at ``msg.data`` metres, or refuse with the reason."""
        depth = msg.data
        now = self.get_clock().now()
        reason = self._refusal(depth, now.nanoseconds)
        if reason is None:
            try:
                plan = plan_maneuver(ManeuverRequest(depth, model=self._model), self._method,
                                     self._laws)
                fields = plan.to_fields()
            except (ValueError, ImportError, NoAdmissibleProfile) as error:
                reason = f'planning failed: {error}'
        if reason is not None:
            self._rejected += 1
            self._last_rejection = f'initial_depth {depth!r} refused: {reason}'
            self.get_logger().error(self._last_rejection)
            self._publish_diagnostics()
            return
        start = now + Duration(nanoseconds=round(self._start_delay_s * 1e9))
        self._plan_pub.publish(plan_to_msg(fields, start))
        self._last_rejection = ''
        self._note_plan(fields, plan.trajectory.duration_s, start.nanoseconds, plan.method,
                        plan.note)
        self.get_logger().info(
            f'plan from {depth:g} m: t_f={plan.trajectory.duration_s:.3f} s, '
            f'k={fields.get("k", math.nan):.6g} 1/s, method {plan.method} ({plan.note}), '
            f'starts at t={start.nanoseconds * 1e-9:.3f} s')
        self._publish_diagnostics()

    def _refusal(self, depth, now_ns):
        """Return why a request for ``depth`` is refused now, or ``None``."""
        if not math.isfinite(depth):
            return 'the depth is not a finite number'
        if depth <= 0.0:
            return 'the depth must be > 0 m (positive down; 0 is the surface)'
        if depth > self._max_depth_m:
            return f'deeper than max_operating_depth_m = {self._max_depth_m:g} m'
        if now_ns == 0:
            return 'the clock has not started (no /clock received yet with use_sim_time)'
        if now_ns < self._in_force_end_ns:
            return (f'a maneuver is in force until t={self._in_force_end_ns * 1e-9:.3f} s '
                    '(one at a time)')
        return None

    def _on_plan_seen(self, msg):
        """Learn the plan in force from the latched topic (after a restart, say)."""
        try:
            fields, start_ns = msg_to_plan_fields(msg)
            method = METHODS[int(fields['method'])]
            duration_s = plan_duration_s(fields)
        except (ValueError, KeyError, IndexError, OverflowError):
            return
        if start_ns + round(duration_s * 1e9) > self._in_force_end_ns:
            self._note_plan(fields, duration_s, start_ns, method, 'learnt from the plan topic')

    def _note_plan(self, fields, duration_s, start_ns, method, note):
        """Remember the plan in force for refusals and diagnostics."""
        self._in_force = {'start_s': start_ns * 1e-9, 't_f_s': duration_s,
                          'k_per_s': fields.get('k', math.nan),
                          'start_depth_m': fields.get('start_depth', math.nan),
                          'method': method, 'note': note}
        self._in_force_end_ns = start_ns + round(duration_s * 1e9)

    def _publish_diagnostics(self):
        """Report the plan in force and the refused requests."""
        level = LEVEL_WARN if self._last_rejection else LEVEL_OK
        message = self._last_rejection or (
            f'plan in force: t_f={self._in_force["t_f_s"]:.3f} s ({self._in_force["method"]})'
            if self._in_force else 'waiting for initial_depth')
        values = {f'plan_{key}': value for key, value in self._in_force.items()}
        values.update({'rejected_inputs': self._rejected,
                       'last_rejection': self._last_rejection, 'method': self._method,
                       'fitted_laws': 'loaded' if self._laws is not None else 'none'})
        self._diag_pub.publish(diagnostics_to_msg(self.get_clock().now(), self.get_name(),
                                                  level, message, values))

    def _check_method(self, method):
        """Refuse an unknown method or one this build lacks."""
        if method not in METHODS:
            return f'unknown method {method!r}; choose one of {", ".join(METHODS)}'
        if method == 'min-time' and importlib.util.find_spec('subdive_ros.min_time') is None:
            return 'the min-time planner is not available in this build'
        return None

    def _check_laws(self, path):
        """Refuse a laws file that does not load; keep it for ``_apply_changes``."""
        try:
            self._pending_laws = load_laws(path) if path else _default_laws()
        except (OSError, ValueError) as error:
            return f'cannot load fitted laws: {error}'
        return None

    def _apply_changes(self, values):
        """Take accepted values into use."""
        self._method = values.get('method', self._method)
        if 'laws_file' in values:
            self._laws_file, self._laws = values['laws_file'], self._pending_laws
        self._max_depth_m = values.get('max_operating_depth_m', self._max_depth_m)
        self._start_delay_s = values.get('start_delay_s', self._start_delay_s)


def _default_laws():
    """Load the installed fitted laws, or ``None`` (the planner then searches)."""
    try:
        return load_laws()
    except (OSError, ValueError):
        return None


def main(args=None):
    """Run the planner node until Ctrl-C or SIGTERM."""
    run_node(PlannerNode, args)
