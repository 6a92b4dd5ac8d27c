"""
The simulated plant: integrates the model exactly with the held ``u_ref`` and owns time.

With ``drive_clock`` (default) a tick thread advances ``/clock`` by ``step_s`` in integer
nanoseconds, paced in wall time by ``real_time_factor``, in lockstep with the controller
(``lockstep.py``). Without it (on the wall clock, as a vehicle's physics) the plant
integrates exactly over the real intervals between events and publishes every
``step_s``. In a fleet the world ticks the plant (``ticked_by_world``, ``world_node``).
Without ``u_ref`` for ``command_timeout_s`` the failsafe (``control/failsafe.py``) stops
the vehicle within the plant's own ``u_max``.

The water (``disturbances.WaterPlant``: gauge noise, disturbances, model mismatch) is
off by default, and then the plant is exactly the ideal model. ``depth`` is the gauge;
``state`` is the TRUE state, a simulator's ground truth for recording and checking,
never for control; ``pressure`` and ``odometry`` are the gauge's draw as a vehicle's
drivers would publish it.
"""

import math
import threading

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.parameter import Parameter
from rclpy.time import Time
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64
from trajectory_msgs.msg import JointTrajectory

from . import interfaces as ifc
from .depth_input import declare_gauge
from .parameters import ChangeChecks, declare
from .plant_resets import PlantResets
from ..control.failsafe import Failsafe
from ..control.limits import LOWER
from ..control.lockstep import Lockstep
from ..control.pacing import WallPacer
from ..control.recording_window import RecordingWindow
from ..core.disturbances import WaterPlant
from ..core.model import DEFAULT_DAMPING_PER_S, DEFAULT_U_MAX, DepthModel
from ..runtime.inbox import Inbox
from ..runtime.node_runtime import LeanNode, run_node
from ..runtime.trust import PublisherWatch

ODOMETRY_FRAME = 'odom'
"""``odometry``'s world frame (REP-105), ENU."""
ODOMETRY_CHILD_FRAME = 'base_link'
"""The vehicle's frame: of ``odometry``'s twist, and where the pressure gauge is."""


class PlantNode(PlantResets, LeanNode):
    """
    Simulate ``h''' + a h'' = u`` under the commands received, and drive ``/clock``.

    Each tick ``t_k``: publish ``depth`` and ``state`` at ``t_k`` (effort = the command held
    over the step that ended at ``t_k``), publish ``/clock = t_k``, wait (at most
    ``command_wait_s`` wall) for the controller's answer, integrate ``[t_k, t_k + step_s]``
    exactly. The wait makes every step fly the controller's answer to its own tick, so the
    result is the same at any real-time factor. The plant is the time source: its own node
    clock is system time (``use_sim_time`` false from construction, so that it never
    subscribes ``/clock``, which an SROS2 policy does not grant it). Once engaged, the
    failsafe stays engaged, the commands ignored and counted, until an ``initial_depth``.

    An ``initial_depth`` puts the plant at rest at that depth (at the next tick) unless a
    plan is in force, from its receipt until its start + ``t_f``: the planner's own rule,
    so the two agree. The clock then waits (at most ``plan_wait_s`` wall) for the plan, so
    that its start lies the same number of ticks ahead at any speed, and the reset draws
    the water's noise afresh from ``seed``: a plan stamped a fixed time after the reset
    flies the same run, draw for draw.

    ``pressure`` and ``odometry`` go out only while a subscriber is matched: a mission that
    flies on ``depth`` has no reader for them, and unheard publications cost CPU at every
    tick. Both derive from the gauge draw of ``depth``, so whether they go out changes no
    number. Once a recorder reports progress, the ticks keep within ``recorder_window``
    state samples of it (``recording_window``); a vehicle has no plant, so nothing on it
    ever waits for a logger.
    """

    def __init__(self, *, context=None, parameter_overrides=None, namespace=None,
                 ticked_by_world=False):
        super().__init__('plant', context=context, namespace=namespace,
                         parameter_overrides=[*(parameter_overrides or ()),
                                              Parameter('use_sim_time', value=False)])
        depth = declare(self, 'initial_depth_m', 100.0, 'Start depth, at rest [m]', 0.0,
                        11000.0, read_only=True)
        damping = declare(self, 'damping_per_s', DEFAULT_DAMPING_PER_S, 'Damping a [1/s]',
                          0.0, 1.0, read_only=True)
        step_s = declare(self, 'step_s', 0.1, 'Integration and clock step [s]', 1e-3, 10.0,
                         read_only=True)
        drive_clock = declare(self, 'drive_clock', True, 'Publish /clock (simulated time)',
                              read_only=True)
        u_max = declare(self, 'u_max', DEFAULT_U_MAX, "The vehicle's own |u| bound [m/s^3]",
                        1e-12, 1.0, read_only=True)
        self._p = {name: declare(self, name, default, text, low, high) for name, default, text,
                   low, high in (
            ('publish_period_s', 0.1, 'depth/state period, whole steps [s]', 1e-3, 3600.0),
            ('real_time_factor', 20.0, 'Simulated s per wall s (0: unpaced)', 0.0, 1e5),
            ('command_timeout_s', 1.0, 'Simulated s without u_ref before the failsafe', 1e-3,
             3600.0),
            ('command_wait_s', 0.5, 'Wall s to wait for the answer to a tick', 0.0, 10.0),
            ('plan_wait_s', 2.0, 'Wall s to wait for a plan after initial_depth', 0.0, 60.0))}
        self._recording = RecordingWindow(
            declare(self, 'recorder_window', 1000, 'state samples the plant may run ahead of '
                    "the recorder's progress [samples]", 2 * ifc.PROGRESS_EVERY,
                    ifc.STREAM_QOS.depth // 2, read_only=True),
            declare(self, 'recorder_stall_s', 5.0, 'wall s without recorder progress before '
                    'the plant stops waiting for it', 0.1, 600.0, read_only=True))
        self._recorder_stalled = False
        water = self._declare_water(damping)
        drive_clock = drive_clock and not ticked_by_world
        ChangeChecks(self, {}, lambda values: self._p.update(
            {name: value for name, value in values.items() if name in self._p}),
            tighten_only={'command_timeout_s': LOWER})
        self._water = WaterPlant(water, DepthModel(damping), step_s, (depth, 0.0, 0.0),
                                 self.get_parameter('seed').value)
        self._step_ns = round(step_s * 1e9)
        self._t_ns, self._ticks, self._u_held = 0, 0, 0.0
        self._sync = Lockstep()
        self._reset_lock = threading.Lock()
        self._held_lock = threading.Lock()  # the command held and its status, read together
        self._requested_depth, self._plan_end_ns = None, 0
        self._failsafe = Failsafe(DepthModel(damping), u_max, step_s)
        self._failsafe_phase = None  # the phase last reported
        self._ignored, self._clamped = 0, 0  # commands ignored by the failsafe, clamped
        self._latest_plan = None  # (fields, start_ns) of the last plan while none was in force
        self._reset_awaiting_plan = None  # the depth of a reset whose plan has not come
        self._lockstep_reported = False
        self._rejected, self._last_rejection = 0, ''
        self._depth_pub = self.create_publisher(Float64, ifc.DEPTH_TOPIC, ifc.STREAM_QOS)
        self._state_pub = self.create_publisher(JointTrajectory, ifc.STATE_TOPIC, ifc.STREAM_QOS)
        self._pressure_pub = self.create_publisher(FluidPressure, ifc.PRESSURE_TOPIC,
                                                   ifc.STREAM_QOS)
        self._odometry_pub = self.create_publisher(Odometry, ifc.ODOMETRY_TOPIC, ifc.STREAM_QOS)
        self._gauge = declare_gauge(self)
        self._pressure_msg, self._odometry_msg = self._sensor_messages(water.gauge_noise_std_m)
        self._diag_pub = self.create_publisher(DiagnosticArray, ifc.DIAGNOSTICS_TOPIC,
                                               ifc.DIAGNOSTICS_QOS)
        self._inbox = None  # the answers, read by the tick thread when ticked
        if drive_clock or ticked_by_world:
            self._inbox = Inbox(self)
            self._inbox.subscribe(Float64, ifc.U_REF_TOPIC, ifc.COMMAND_QOS, self._on_command,
                                  with_info=True)
            self._inbox.subscribe(JointTrajectory, ifc.REFERENCE_TOPIC, ifc.STREAM_QOS,
                                  self._on_reference)
        else:
            self.create_subscription(Float64, ifc.U_REF_TOPIC, self._on_command,
                                     ifc.COMMAND_QOS)
            self.create_subscription(JointTrajectory, ifc.REFERENCE_TOPIC, self._on_reference,
                                     ifc.STREAM_QOS)
        self.create_subscription(Float64, ifc.INITIAL_DEPTH_TOPIC, self._on_initial_depth,
                                 ifc.COMMAND_QOS, event_callbacks=SubscriptionEventCallbacks())
        self.create_subscription(JointState, ifc.PLAN_TOPIC, self._on_plan, ifc.LATCHED_QOS)
        self._state_topic = self.resolve_topic_name(ifc.STATE_TOPIC)
        self.create_subscription(JointState, ifc.RECORDER_PROGRESS_TOPIC,
                                 self._on_recorder_progress, ifc.PROGRESS_QOS)
        self._commanders = {}  # topic -> the nodes publishing it, when more than one
        self._watches = [PublisherWatch(self, self.resolve_topic_name(topic))
                         for topic in (ifc.U_REF_TOPIC, ifc.PLAN_TOPIC)]
        self.create_timer(1.0, self._on_steady_timer,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._stop, self._thread = threading.Event(), None
        self._wall_clock, self._following = False, False
        self._effective_ns = None  # since when the command held applies (wall clock)
        self._delay_ms = {'last': 0.0, 'max': 0.0}  # u_ref's transport (wall clock)
        if drive_clock:
            self._clock_pub = self.create_publisher(ClockMsg, ifc.CLOCK_TOPIC, ifc.CLOCK_QOS)
            self._thread = threading.Thread(target=self._run, name='plant_ticks', daemon=True)
            self._thread.start()
        elif not ticked_by_world:
            self._wall_clock = True
            self.create_timer(step_s, self._on_timer)

    def _sensor_messages(self, noise_std_m):
        """
        Return the ``pressure`` and ``odometry`` messages that every tick fills in.

        Made once, with what does not change (the noise as their variance, the frames):
        a tick sets only the stamp and the numbers, for it is in the lockstep's hot path.
        """
        pressure = FluidPressure(variance=self._gauge.variance_pa2(noise_std_m))
        pressure.header.frame_id = ODOMETRY_CHILD_FRAME
        odometry = Odometry(child_frame_id=ODOMETRY_CHILD_FRAME)
        odometry.header.frame_id = ODOMETRY_FRAME
        odometry.pose.covariance[14] = noise_std_m ** 2
        return pressure, odometry

    @property
    def _x(self):
        """Return the true state (depth, velocity, acceleration)."""
        return self._water.state

    def _run(self):
        """Tick until stopped: publish, await the answer, integrate, pace."""
        pacer = WallPacer()
        try:
            while not self._stop.is_set():
                self.open_tick(publish_clock=True)
                self.close_tick(self._p['command_wait_s'])
                delay = pacer.delay_s(self._step_ns, self._p['real_time_factor'])
                if delay > 0.0:
                    self._stop.wait(delay)
        except Exception:  # publishing after a signal shut the context down: end quietly
            if self.context.ok() and not self._stop.is_set():
                raise

    def open_tick(self, publish_clock=False):
        """
        Start tick ``t_k``: publish depth, state (and the clock).

        First await (each bounded) an ``initial_depth`` whose plan came first, an expected
        plan and room in the recorder's window. The reset and its hold are decided
        together (``_take_reset``), so the hold, reported stamped ``t_k``, is at the very
        tick of the reset. Each hold is reported as it begins.
        """
        self._sync.await_arrival('reset', self._publish_diagnostics)
        reset_to, hold = self._take_reset()
        if hold:
            self._sync.await_arrival('plan', self._publish_diagnostics)
        if self._recording.await_room():
            self.get_logger().warning(
                f'the recorder made no progress for {self._recording.stall_s:g} s: no '
                'longer waiting for it (its bag may miss samples from here)')
        self._report_recorder()
        self._inbox.take()  # what came between the ticks answers no tick to come
        self._publish_tick(publish_clock, reset_to)

    def close_tick(self, wait_s):
        """End tick ``t_k``: await the answer (at most ``wait_s`` wall), integrate, report."""
        self._advance(self._sync.await_answer(wait_s, self._inbox.wait))
        if self._sync.answering != self._lockstep_reported:  # report it at once
            self._lockstep_reported = self._sync.answering
            self._publish_diagnostics()

    @property
    def step_ns(self):
        """Return the integration step [ns]."""
        return self._step_ns

    @property
    def sim_time_ns(self):
        """Return the simulated time of the next tick [ns]."""
        return self._t_ns

    @property
    def command_wait_s(self):
        """Return the wall seconds to wait for the controller's answer to a tick."""
        return self._p['command_wait_s']

    def _on_timer(self):
        """Without ``drive_clock``: catch up with the node's clock, then publish at ``now``."""
        self._follow_clock()
        self._publish_tick(False, self._take_reset()[0])
        self._ticks += 1

    def _follow_clock(self):
        """
        Integrate exactly from the last event to ``now`` on the node's clock, the command held.

        A plant on the wall clock (``drive_clock: false``, as a vehicle's physics): timer
        ticks come late by milliseconds, now and then by a hundred, and commands arrive
        between them. Integrating a fixed ``step_s`` per tick would lose or add time at
        each late tick, and applying a command at the next tick would hold the old one too
        long: the vehicle ends off its target (above the surface, at the end of a
        surfacing). Instead the state is integrated over the exact interval since the last
        event (a tick, or a command's arrival: ``_on_command`` calls this first), with the
        command held then.
        Nothing is integrated before the clock has started (a simulated clock at 0), from
        the first event on that clock, or across a jump back.
        """
        now_ns = self.get_clock().now().nanoseconds
        if self._following and now_ns > self._t_ns:
            interval_s = (now_ns - self._t_ns) * 1e-9
            self._water.hold(self._command_held(self._sync.command, interval_s), interval_s)
        self._t_ns, self._following = now_ns, now_ns > 0

    def _publish_tick(self, publish_clock, reset_to):
        """Apply the reset ``reset_to`` (if any), publish depth/state (when due), the clock."""
        if reset_to is not None:
            with self._held_lock:
                self._water, self._u_held = self._fresh_water(reset_to), 0.0
                released = self._failsafe.engaged
                self._failsafe.release()
            self.get_logger().info(f'at rest at {reset_to:g} m' + (
                ': failsafe released, following u_ref' if released else ''))
            if released:
                self._report_failsafe()
        self._sync.begin_tick(self._t_ns)
        if self._ticks % max(1, round(self._p['publish_period_s'] * 1e9 / self._step_ns)) == 0:
            depth_m = self._water.measure_depth_m()
            stamp = Time(nanoseconds=self._t_ns).to_msg()
            self._depth_pub.publish(Float64(data=depth_m))
            if self._pressure_pub.get_subscription_count():
                pressure = self._pressure_msg
                pressure.header.stamp = stamp
                pressure.fluid_pressure = self._gauge.pressure_pa(depth_m)
                self._pressure_pub.publish(pressure)
            if self._odometry_pub.get_subscription_count():
                odometry = self._odometry_msg
                odometry.header.stamp = stamp
                odometry.pose.pose.position.z = -depth_m
                odometry.twist.twist.linear.z = -float(self._x[1])
                self._odometry_pub.publish(odometry)
            self._state_pub.publish(ifc.state_to_msg(Time(nanoseconds=self._t_ns), self._x,
                                                     self._u_held))
            self._recording.published(self._t_ns)
        if publish_clock:
            self._clock_pub.publish(ClockMsg(clock=TimeMsg(sec=self._t_ns // 1_000_000_000,
                                                           nanosec=self._t_ns % 1_000_000_000)))

    def _advance(self, u):
        """
        Integrate one step exactly with ``u`` held (or the failsafe's command after a timeout).

        The command held is set before a change of status is reported, so that the report
        states the command applied.
        """
        self._water.step(self._command_held(u, self._step_ns * 1e-9))
        self._t_ns += self._step_ns
        self._ticks += 1

    def _command_held(self, u, interval_s):
        """
        Return the command to hold over the next ``interval_s`` [s]: ``u``, or the failsafe's.

        The failsafe engages when no ``u_ref`` came for ``command_timeout_s``, from the
        true state and the command held; each change of its phase is reported at once.
        """
        last_ns = self._sync.command_ns
        timed_out = last_ns is not None and (self._t_ns - last_ns
                                             > self._p['command_timeout_s'] * 1e9)
        t_s = self._t_ns * 1e-9
        with self._held_lock:
            if timed_out and not self._failsafe.engaged:
                self._failsafe.engage(t_s, self._x, self._u_held)
            if self._failsafe.engaged:
                u = self._failsafe.command(t_s, self._x, interval_s)
            self._u_held = u
        if self._failsafe.phase != self._failsafe_phase:
            self._report_failsafe()
        return self._u_held

    def _report_failsafe(self):
        """Log and report the failsafe's phase and what it does."""
        self._failsafe_phase = self._failsafe.phase
        if self._failsafe_phase is not None:
            self.get_logger().warning(f'no u_ref for command_timeout_s: failsafe '
                                      f'{self._failsafe.note}')
        self._publish_diagnostics()

    def _on_command(self, msg, info):
        """Take a finite command; refuse anything else."""
        if not math.isfinite(msg.data):
            return self._reject(f'u_ref {msg.data!r} is not finite: ignored')
        u_max = self._failsafe.model.u_max
        u = min(max(msg.data, -u_max), u_max)
        if u != msg.data:
            self._clamped += 1
            self.get_logger().error(f'u_ref {msg.data!r} is beyond u_max {u_max:g}: clamped',
                                    throttle_duration_sec=1.0)
        if self._failsafe.engaged:
            self._ignored += 1
        elif self._wall_clock:
            self._follow_clock()
            self._apply_since_sent(u, info['source_timestamp'])
        self._sync.on_command(u)

    def _apply_since_sent(self, u, sent_ns):
        """
        Make the arriving command ``u`` count from when it was sent (wall clock).

        A simulated vehicle's actuator is not behind a DDS link: the command takes effect
        when the controller sent it (the sample's source timestamp, on the same system
        clock). It is learnt on arrival, milliseconds later, more while this executor is
        busy: applied from then, that jitter alone moves a maneuver's end (the first
        command, a step to -u_max, counts most). The state is made
        exact by superposition (``WaterPlant.change_command_since``); what was published
        in between stays as published. The send time is taken within
        ``command_timeout_s`` before now (an older command would have timed out), never
        before the previous command's, and never in the future, so a skewed or forged
        stamp moves nothing beyond that; the transport delay is reported.
        """
        now_ns = self._t_ns
        delay_ms = (now_ns - sent_ns) * 1e-6
        self._delay_ms = {'last': delay_ms, 'max': max(self._delay_ms['max'], delay_ms)}
        earliest_ns = now_ns - round(self._p['command_timeout_s'] * 1e9)
        if self._effective_ns is not None:
            earliest_ns = max(earliest_ns, self._effective_ns)
        since_ns = min(now_ns, max(earliest_ns, sent_ns))
        if self._following and since_ns < now_ns:
            self._water.change_command_since(u - self._u_held, (now_ns - since_ns) * 1e-9)
        self._effective_ns = since_ns

    def _on_reference(self, msg):
        """Pass the controller's reference to the handshake."""
        if msg.points and msg.points[0].effort:
            self._sync.on_reference(ifc.stamp_to_ns(msg.header.stamp), msg.points[0].effort[0])

    def _on_recorder_progress(self, msg):
        """Take the recorder's progress on this plant's ``state`` topic."""
        if msg.name and msg.name[0] == self._state_topic:
            self._recording.on_progress(ifc.stamp_to_ns(msg.header.stamp))

    def _report_recorder(self):
        """Report a change of the recorder's status (stalled, or progressing again) at once."""
        if self._recording.stalled != self._recorder_stalled:
            self._recorder_stalled = self._recording.stalled
            self._publish_diagnostics()

    def _reject(self, reason):
        """Count, log and report a refused input."""
        self._rejected, self._last_rejection = self._rejected + 1, reason
        self.get_logger().error(reason)
        self._publish_diagnostics()

    def _on_steady_timer(self):
        """Look for a second commander (1 Hz, steady clock), then report."""
        found = {}
        for watch in self._watches:
            nodes = watch.others(())
            if len(nodes) > 1:
                found[watch.topic] = nodes
        if found != self._commanders:
            for topic, nodes in found.items():
                self.get_logger().error(f'a second commander on {topic}: {", ".join(nodes)} '
                                        'publish it')
        self._commanders = found
        self._publish_diagnostics()

    def _publish_diagnostics(self):
        """Report the simulated state, the command status and refused inputs."""
        with self._held_lock:
            u_held, phase, note = self._u_held, self._failsafe.phase, self._failsafe.note
        status = (f'failsafe {phase}: {note}' if phase is not None else
                  'no command yet (u = 0)' if self._sync.command_ns is None else
                  'following u_ref')
        level = (ifc.LEVEL_WARN if phase is not None or self._last_rejection or self._clamped
                 else ifc.LEVEL_OK)
        recorder = ('stalled: not waited for' if self._recording.stalled else
                    'following' if self._recording.following else 'none')
        values = {'sim_time_s': self._t_ns * 1e-9, 'depth_m': float(self._x[0]),
                  'velocity_mps': float(self._x[1]), 'acceleration_mps2': float(self._x[2]),
                  'u_applied': u_held, 'command': status, 'u_max': self._failsafe.model.u_max,
                  'failsafe': phase or 'off',
                  'failsafe_hold_depth_m': ('' if self._failsafe.hold_depth_m is None
                                            else self._failsafe.hold_depth_m),
                  'commands_ignored_by_failsafe': self._ignored,
                  'commands_clamped': self._clamped,
                  'disturbance_mps3': float(self._water.disturbance_mps3),
                  'lockstep': 'on' if self._sync.answering else 'free-run',
                  'missed_answers': self._sync.missed,
                  'plan_in_force_until_s': self._plan_end_ns * 1e-9,
                  'clock_held_for_plan': str(self._sync.holding('plan')).lower(),
                  'clock_held_for_reset': str(self._sync.holding('reset')).lower(),
                  'rejected_inputs': self._rejected, 'last_rejection': self._last_rejection,
                  'recorder': recorder, 'recorder_waits': self._recording.waits}
        if self._wall_clock:
            values.update({f'u_ref_delay_{name}_ms': value
                           for name, value in self._delay_ms.items()})
        commanders = '; '.join(f'{topic}: {", ".join(nodes)}'
                               for topic, nodes in self._commanders.items())
        values['second_commanders'] = commanders
        if self._recording.stalled:
            level, status = max(level, ifc.LEVEL_WARN), f'{status}; recorder stalled'
        if commanders:
            level, status = ifc.LEVEL_ERROR, f'{status}; second commander on {commanders}'
        self._diag_pub.publish(ifc.diagnostics_to_msg(
            Time(nanoseconds=self._t_ns), self.get_name(), level, status, values,
            hardware_id=self.get_fully_qualified_name()))

    def stop_ticks(self):
        """Stop ticking: wake every wait of the handshake for good."""
        self._stop.set()
        self._sync.stop()
        self._recording.stop()
        if self._inbox is not None:
            self._inbox.wake()

    def destroy_node(self):
        """Stop the tick thread, then destroy the node."""
        self.stop_ticks()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._inbox is not None:
            self._inbox.destroy()
        return super().destroy_node()


def main(args=None):
    """Run the plant node until Ctrl-C or SIGTERM; return the exit status."""
    return run_node(PlantNode, args)
