"""
The controller's depth sources over DDS: pressure and odometry from an independent node.

A controller process alone, on simulated time from the test's own ``/clock`` (held at
``NOW_S``, published every 0.1 s wall); the probe
(a private context) publishes ``FluidPressure`` or ``Odometry`` messages and reads what
the controller made of them on ``/diagnostics`` (``last_depth_m``, the refusal counts),
and calls ``~/zero_depth`` with an rclpy client of its own. A planner process plans a
``target_depth`` from the pressure the probe publishes.
"""

import math

from builtin_interfaces.msg import Time as TimeMsg
from mission_helpers import Pipeline
from nav_msgs.msg import Odometry
import pytest
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure
from std_msgs.msg import Float64
from std_srvs.srv import Trigger
from subdive_ros.nodes import interfaces as ifc

pytestmark = pytest.mark.ros
NOW_S = 10
"""The simulated time the probe's clock holds [s]."""


def stamp(seconds):
    """Return a message stamp ``seconds`` [s] into simulated time."""
    return TimeMsg(sec=int(seconds), nanosec=round((seconds % 1) * 1e9))


class Controller:
    """A controller process with ``depth_source``, the probe's clock and sensor publisher."""

    def __init__(self, tmp_path, name, source, **parameters):
        self.run = Pipeline(tmp_path, name, {'controller': {'depth_source': source,
                                                            **parameters}},
                            nodes=('controller',), topics=('/diagnostics',))
        self.source = source

    def __enter__(self):
        run = self.run.__enter__()
        msg_type, topic = ((FluidPressure, ifc.PRESSURE_TOPIC) if self.source == 'pressure'
                           else (Odometry, ifc.ODOMETRY_TOPIC))
        self.topic = topic
        clock = run.probe.publisher(Clock, ifc.CLOCK_TOPIC, ifc.CLOCK_QOS)
        self.sensor = run.probe.publisher(msg_type, topic, ifc.STREAM_QOS)
        run.wait('the controller on /clock and the sensor topic', lambda: run.probe.matched(
            ifc.CLOCK_TOPIC) and run.probe.matched(topic))
        held = Clock(clock=stamp(NOW_S))  # a held clock, as a plant waiting for a plan
        run.probe.node.create_timer(0.1, lambda: clock.publish(held))
        run.wait_ready()
        return self

    def prime(self):
        """
        Stream a reading of depth 0 until the controller has one, then stop and settle.

        The subscription is best effort (``SENSOR_QOS``): a sample sent before the reader
        has matched the writer is lost, as a live sensor's first samples are. Repeats of
        the reading are refused as not newer (counted under ``refused_older``): the checks
        after this compare counts with the last report before each message.
        """
        if self.source == 'pressure':
            first = pressure(101325.0, NOW_S - 1.0)
        else:
            first = Odometry()
            first.header.stamp = stamp(NOW_S - 1.0)
        probe = self.run.probe
        timer = probe.node.create_timer(0.1, lambda: self.sensor.publish(first))
        self.report('the first reading taken', depth_is(0.0), 0)
        probe.node.destroy_timer(timer)
        self.report('a report after the last repeat', lambda values: True, probe.mark())

    def latest(self):
        """Return the values of the controller's last report received."""
        return self.run.probe.last_values('controller')

    def __exit__(self, *exc_info):
        self.run.__exit__(*exc_info)

    def publish(self, msg):
        """Publish a sensor message; return the probe's mark before it."""
        mark = self.run.probe.mark()
        self.sensor.publish(msg)
        return mark

    def report(self, what, predicate, after):
        """Wait for a controller report after ``after`` that ``predicate(values)`` holds."""
        found = {}

        def seen():
            found['item'] = self.run.probe.status('controller', predicate, after)
            return found['item'] is not None
        self.run.wait(what, seen)
        return found['item'][5]

    def zero_depth(self):
        """Call ``/controller/zero_depth`` from the probe; return the response."""
        return self.run.call(Trigger, '/controller/zero_depth')


def pressure(pa, at_s, variance=0.0):
    """Return a ``FluidPressure`` of ``pa`` [Pa] stamped ``at_s`` [s]."""
    msg = FluidPressure(fluid_pressure=pa, variance=variance)
    msg.header.stamp = stamp(at_s)
    return msg


def depth_is(value):
    """Return a predicate: the controller's last depth is ``value`` [m] (to 1e-9)."""
    return lambda values: (values.get('last_depth_m', '') != ''
                           and abs(float(values['last_depth_m']) - value) < 1e-9)


def test_pressure_gives_the_hand_computed_depth_and_hostile_readings_change_nothing(
        tmp_path):
    with Controller(tmp_path, 'depth_input_pressure', 'pressure') as controller:
        refused = controller.zero_depth()
        assert not refused.success and 'no pressure reading' in refused.message
        controller.prime()
        # 101325 Pa + 5 m x 1025 kg/m^3 x 9.80665 m/s^2 = 151584.08125 Pa
        mark = controller.publish(pressure(151584.08125, NOW_S - 0.5))
        controller.report('depth 5 m from 151584.08125 Pa', depth_is(5.0), mark)
        counts = ('refused_values', 'refused_older', 'refused_future')
        for bad, count in ((pressure(math.nan, NOW_S - 0.4), 'refused_values'),
                           (pressure(-3.0, NOW_S - 0.3), 'refused_values'),
                           (pressure(101325.0 + 10051.81625 * 12000.0, NOW_S - 0.2),
                            'refused_values'),
                           (pressure(111376.81625, NOW_S - 0.6), 'refused_older'),
                           (pressure(111376.81625, NOW_S + 2.0), 'refused_future')):
            before = controller.latest()
            want = {key: int(before[key]) + (key == count) for key in counts}
            mark = controller.publish(bad)
            values = controller.report(f'{count} counted', lambda values, want=want: all(
                int(values[key]) == n for key, n in want.items()), mark)
            assert float(values['last_depth_m']) == pytest.approx(5.0, abs=1e-9)
        mark = controller.publish(pressure(111376.81625, NOW_S))
        controller.report('depth 1 m from 111376.81625 Pa', depth_is(1.0), mark)
        answer = controller.zero_depth()
        assert answer.success and '111377 Pa' in answer.message
        mark = controller.publish(pressure(111376.81625 + 10051.81625 * 2.0, NOW_S + 0.05))
        values = controller.report('2 m below the zeroed surface', depth_is(2.0), mark)
        assert float(values['surface_pressure_pa']) == 111376.81625


@pytest.mark.parametrize(('convention', 'z_m'), [('enu', -42.5), ('ned', 42.5)])
def test_odometry_in_enu_and_ned_gives_the_depth(tmp_path, convention, z_m):
    with Controller(tmp_path, f'depth_input_odometry_{convention}', 'odometry',
                    odometry_frame_convention=convention) as controller:
        controller.prime()
        msg = Odometry()
        msg.header.stamp = stamp(NOW_S)
        msg.pose.pose.position.z = z_m
        mark = controller.publish(msg)
        values = controller.report('depth 42.5 m from odometry', depth_is(42.5), mark)
        assert values['depth_source'] == 'odometry'
        answer = controller.zero_depth()
        assert not answer.success and 'only a pressure source' in answer.message


def test_the_planner_plans_a_target_depth_from_the_pressure_reading(tmp_path):
    with Pipeline(tmp_path, 'depth_input_planner', {'planner': {'depth_source': 'pressure'}},
                  nodes=('planner',), topics=('plan', '/diagnostics')) as run:
        clock = run.probe.publisher(Clock, ifc.CLOCK_TOPIC, ifc.CLOCK_QOS)
        gauge = run.probe.publisher(FluidPressure, ifc.PRESSURE_TOPIC, ifc.STREAM_QOS)
        target = run.probe.publisher(Float64, ifc.TARGET_DEPTH_TOPIC, ifc.COMMAND_QOS)
        run.wait('the planner on /clock, pressure and target_depth', lambda: all(
            run.probe.matched(topic) for topic in (
                ifc.CLOCK_TOPIC, ifc.PRESSURE_TOPIC, ifc.TARGET_DEPTH_TOPIC)))
        held = Clock(clock=stamp(NOW_S))
        reading = pressure(151584.08125, NOW_S - 0.5)  # 5 m, by hand (above)
        run.probe.node.create_timer(0.1, lambda: (clock.publish(held), gauge.publish(reading)))
        run.wait('the planner clocked', lambda: run.probe.status(
            'planner', lambda values: values.get('clock') == 'running') is not None)
        target.publish(Float64(data=2.0))
        run.wait('the plan', lambda: run.probe.plans)
        _, fields, _ = run.probe.plans[-1]
        assert fields['start_depth'] == pytest.approx(5.0, abs=1e-9)
        assert (fields['start_velocity'], fields['target_depth']) == (0.0, 2.0)
