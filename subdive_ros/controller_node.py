"""
The controller node: the latched ``plan`` in, ``u_ref`` and ``reference`` out on a timer.

Each received plan is rebuilt and checked with ``plan_from_fields``; a malformed plan, or
one whose exact ``max |u|`` exceeds ``u_max``, is refused and the plan in force kept. At
every tick ``t_k`` (``rate_hz``, on the node's clock: simulated time with
``use_sim_time``) it publishes the command to hold over ``[t_k, t_k + period]``: the exact
mean of ``u_ref`` over that period (``held_command``), zero before a plan and after
``t_f``, clamped to ``+-u_max`` as a last defence (never NaN); and, once a plan is known,
the reference state at ``t_k`` (effort = the published command).
"""

import math

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from trajectory_msgs.msg import JointTrajectory

from .interfaces import (COMMAND_QOS, DIAGNOSTICS_QOS, diagnostics_to_msg,
                         DIAGNOSTICS_TOPIC, LATCHED_QOS, LEVEL_ERROR, LEVEL_OK, LEVEL_WARN,
                         msg_to_plan_fields, PLAN_TOPIC, REFERENCE_TOPIC, state_to_msg,
                         STREAM_QOS, U_REF_TOPIC)
from .model import DEFAULT_DAMPING_PER_S, DEFAULT_U_MAX, DepthModel
from .node_runtime import ChangeChecks, declare, run_node
from .plan import held_command, plan_from_fields


class ControllerNode(Node):
    """Fly the plan in force open loop, one held command per tick."""

    def __init__(self, *, context=None, parameter_overrides=None, namespace=None):
        super().__init__('controller', context=context, namespace=namespace,
                         parameter_overrides=parameter_overrides)
        rate_hz = declare(self, 'rate_hz', 10.0, 'Command rate [Hz]; the period is the hold',
                          0.01, 1000.0, read_only=True)
        self._damping = declare(self, 'damping_per_s', DEFAULT_DAMPING_PER_S,
                                'Damping a [1/s]', 0.0, 1.0, read_only=True)
        self._u_max = declare(self, 'u_max', DEFAULT_U_MAX,
                              'Limit of |u| [m/s^3]: plans beyond it are refused, every '
                              'command clamped to it; may be lowered at run time', 1e-9, 1e-3)
        self._period_ns = round(1e9 / rate_hz)
        ChangeChecks(self, {}, self._apply_changes)
        self._u_pub = self.create_publisher(Float64, U_REF_TOPIC, COMMAND_QOS)
        self._reference_pub = self.create_publisher(JointTrajectory, REFERENCE_TOPIC, STREAM_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                               DIAGNOSTICS_QOS)
        self.create_subscription(JointState, PLAN_TOPIC, self._on_plan, LATCHED_QOS)
        self._plan = None
        self._start_ns = 0
        self._state = 'idle'
        self._refused = 0
        self._last_refusal = ''
        self._last_u = 0.0
        self.create_timer(self._period_ns * 1e-9, self._on_tick)
        self.create_timer(1.0, self._publish_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _on_plan(self, msg):
        """Take a checked plan into force, or refuse it and keep the one in force."""
        try:
            fields, start_ns = msg_to_plan_fields(msg)
            plan = plan_from_fields(fields, DepthModel(self._damping, self._u_max))
        except ValueError as error:
            self._refused += 1
            self._last_refusal = f'plan refused: {error}'
            self.get_logger().error(f'{self._last_refusal} (keeping the plan in force)')
            self._publish_diagnostics()
            return
        self._plan, self._start_ns, self._last_refusal = plan, start_ns, ''
        self.get_logger().info(f'plan accepted: t_f={plan.trajectory.duration_s:.3f} s, '
                               f'start t={start_ns * 1e-9:.3f} s, method {plan.method}')
        self._publish_diagnostics()

    def _on_tick(self):
        """Publish the command held over the coming period and the reference now."""
        now = self.get_clock().now()
        u = 0.0
        if self._plan is not None:
            trajectory = self._plan.trajectory
            since_start_s = (now.nanoseconds - self._start_ns) * 1e-9
            state = ('pending' if since_start_s + self._period_ns * 1e-9 <= 0.0 else
                     'done' if since_start_s >= trajectory.duration_s else 'active')
            if state == 'active':
                u = held_command(trajectory, since_start_s, self._period_ns * 1e-9)
            if state != self._state:
                self._state = state
                self.get_logger().info(f'maneuver {state} at t={now.nanoseconds * 1e-9:.3f} s')
        u = self._clamp(u)
        self._u_pub.publish(Float64(data=u))
        if self._plan is not None:
            self._reference_pub.publish(state_to_msg(now, trajectory.states(since_start_s), u,
                                                     since_start_s))
        self._last_u = u

    def _clamp(self, u):
        """Return ``u`` within ``+-u_max``; 0 (with an error) if it is not a number."""
        if not math.isfinite(u):
            self.get_logger().error(f'command {u!r} is not finite: publishing 0')
            return 0.0
        return min(max(u, -self._u_max), self._u_max)

    def _publish_diagnostics(self):
        """Report the controller's state, the plan in force and refused plans."""
        level = LEVEL_WARN if self._last_refusal else LEVEL_OK
        if self._plan is not None and self._plan.trajectory.max_abs_u > self._u_max:
            level = LEVEL_ERROR
        values = {'state': self._state, 'refused_plans': self._refused,
                  'last_refusal': self._last_refusal, 'last_u': self._last_u,
                  'u_max': self._u_max, 'period_s': self._period_ns * 1e-9}
        message = f'{self._state}'
        if self._plan is not None:
            values.update({'plan_start_s': self._start_ns * 1e-9,
                           't_f_s': self._plan.trajectory.duration_s,
                           'method': self._plan.method,
                           'plan_max_abs_u': self._plan.trajectory.max_abs_u})
            message += f': plan t_f={self._plan.trajectory.duration_s:.3f} s'
        if self._last_refusal:
            message += f'; {self._last_refusal}'
        self._diag_pub.publish(diagnostics_to_msg(self.get_clock().now(), self.get_name(),
                                                  level, message, values))

    def _apply_changes(self, values):
        """Take a new ``u_max`` into use: it clamps at once and checks the next plan."""
        if 'u_max' in values:
            self._u_max = values['u_max']
            if self._plan is not None and self._plan.trajectory.max_abs_u > self._u_max:
                self.get_logger().warning('the plan in force exceeds the new u_max: '
                                          'its commands are clamped')


def main(args=None):
    """Run the controller node until Ctrl-C or SIGTERM."""
    run_node(ControllerNode, args)
