"""
One simulated world: several vehicles, one ``/clock``, in lockstep with every controller.

Each vehicle is a ``PlantNode`` in its own namespace (``vehicles``: ``sub1`` gives
``/sub1/plant`` with ``/sub1/depth``, ...), made in this process and ticked by the world
instead of by a thread of its own (``ticked_by_world``): the same code integrates,
publishes, reports and times out as in a lone plant, so a vehicle's result in a fleet is,
to the bit, the one it has alone. Its parameters come from the parameter file under its
full name (``/sub1/plant:``) or ``/**/plant:``; ``initial_depths_m`` overrides
``initial_depth_m`` per vehicle. One DDS participant carries them all, and one ``/clock``
is the only way several vehicles share a domain (``clock_watch``).
"""

import threading
import time

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidNamespaceException
from rclpy.parameter import Parameter
from rclpy.time import Time
from rclpy.validate_namespace import validate_namespace
from rosgraph_msgs.msg import Clock as ClockMsg

from . import interfaces as ifc
from .parameters import ChangeChecks, declare
from .plant_node import PlantNode
from ..control.pacing import WallPacer
from ..runtime.node_runtime import LeanNode, run_node

MAX_VEHICLES = 16
"""Most vehicles one world simulates (one process: ticks are serial, see bench_fleet.py)."""


def check_vehicles(namespaces, initial_depths_m=()):
    """
    Return ``namespaces`` as absolute names; raise ``ValueError`` with the reason if bad.

    Bad: none, more than ``MAX_VEHICLES``, a repeat, an invalid namespace, or
    ``initial_depths_m`` neither empty nor one per vehicle.
    """
    if not namespaces:
        raise ValueError('vehicles must name at least one namespace')
    if len(namespaces) > MAX_VEHICLES:
        raise ValueError(f'{len(namespaces)} vehicles: at most {MAX_VEHICLES} per world')
    names = ['/' + name.strip('/') for name in namespaces]
    for name in names:
        if name == '/':
            raise ValueError('a vehicle needs a namespace of its own, not /')
        try:
            validate_namespace(name)
        except InvalidNamespaceException as error:
            raise ValueError(f'vehicle namespace {name!r} is invalid: '
                             f'{str(error).splitlines()[0]}') from None
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise ValueError(f'vehicle namespace repeated: {", ".join(repeated)}')
    if initial_depths_m and len(initial_depths_m) != len(names):
        raise ValueError(f'{len(initial_depths_m)} initial depths for {len(names)} vehicles')
    return names


class WorldNode(LeanNode):
    """
    Integrate every vehicle's plant and drive the one ``/clock``.

    Each tick ``t_k``: every vehicle publishes depth and state (after waiting, bounded by
    its ``plan_wait_s``, for a plan its ``initial_depth`` triggered), the world publishes
    ``/clock = t_k`` once, then waits for every vehicle's answer against one deadline per
    vehicle, ``command_wait_s`` after the clock. A vehicle whose controller died so costs
    the others one wait, then free-runs (its failsafe stops it after
    ``command_timeout_s``) while the rest stay in lockstep. Every vehicle has the same
    ``step_s``. A second publisher of ``/clock`` is an ERROR, and the world holds its clock
    (no vehicle moves) until it is gone: two time sources would split every node's time.
    """

    def __init__(self, *, context=None, parameter_overrides=None):
        super().__init__('world', context=context, parameter_overrides=parameter_overrides)
        namespaces = declare(self, 'vehicles', ['sub1'], 'namespaces of the vehicles',
                             read_only=True, constraints=f'unique, at most {MAX_VEHICLES}')
        depths = declare(self, 'initial_depths_m', [0.0], 'start depth per vehicle [m]; '
                         '[0.0] = each plant its own initial_depth_m', read_only=True)
        self._p = {'real_time_factor': declare(self, 'real_time_factor', 20.0,
                                               'Simulated s per wall s (0: unpaced)', 0.0, 1e5)}
        if self.get_parameter('use_sim_time').value:  # the world is the time source
            self.set_parameters([Parameter('use_sim_time', value=False)])
        ChangeChecks(self, {}, lambda values: self._p.update(
            {name: value for name, value in values.items() if name in self._p}))
        depths = [] if list(depths) == [0.0] else [float(d) for d in depths]
        names = check_vehicles(list(namespaces), depths)
        self.plants = []
        try:
            for index, name in enumerate(names):
                extra = ([Parameter('initial_depth_m', value=depths[index])] if depths else [])
                self.plants.append(PlantNode(context=self.context, namespace=name,
                                             ticked_by_world=True, parameter_overrides=extra))
            steps = {plant.step_ns for plant in self.plants}
            if len(steps) > 1:
                raise ValueError('every vehicle needs the same step_s (one clock), got '
                                 + ', '.join(f'{s * 1e-9:g} s' for s in sorted(steps)))
        except BaseException:
            self._destroy_plants()
            raise
        self._step_ns = self.plants[0].step_ns
        self._clock_pub = self.create_publisher(ClockMsg, ifc.CLOCK_TOPIC, ifc.CLOCK_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, ifc.DIAGNOSTICS_TOPIC,
                                               ifc.DIAGNOSTICS_QOS)
        self._clock_free = threading.Event()
        self._clock_free.set()
        self._stop, self._thread = threading.Event(), None
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, self._watch, clock=steady)
        self._start_timer = self.create_timer(0.0, self._start, clock=steady)

    def _start(self):
        """Once spun: spin the vehicles' plants with this node, then start the ticks."""
        self._start_timer.cancel()
        for plant in self.plants:
            self.executor.add_node(plant)
        self._thread = threading.Thread(target=self._run, name='world_ticks', daemon=True)
        self._thread.start()
        self.get_logger().info(f'{len(self.plants)} vehicles: ' + ', '.join(
            plant.get_namespace() for plant in self.plants))

    def _run(self):
        """Tick until stopped: every vehicle publishes, one clock, every answer, pace."""
        pacer = WallPacer()
        try:
            while not self._stop.is_set():
                self._clock_free.wait()
                for plant in self.plants:
                    plant.open_tick()
                t_ns = self.plants[0].sim_time_ns
                self._clock_pub.publish(ClockMsg(clock=TimeMsg(
                    sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)))
                published = time.monotonic()
                for plant in self.plants:
                    wait_s = plant.command_wait_s
                    if wait_s > 0.0:  # the deadline is per vehicle, from the clock
                        wait_s = max(published + wait_s - time.monotonic(), 1e-9)
                    plant.close_tick(wait_s)
                delay = pacer.delay_s(self._step_ns, self._p['real_time_factor'])
                if delay > 0.0:
                    self._stop.wait(delay)
        except Exception:  # publishing after a signal shut the context down: end quietly
            if self.context.ok() and not self._stop.is_set():
                raise

    def _watch(self):
        """Hold the clock while another node publishes ``/clock``; report the world (1 Hz)."""
        others = self.count_publishers(ifc.CLOCK_TOPIC) - 1
        if others > 0 and self._clock_free.is_set():
            self._clock_free.clear()
            self.get_logger().error(f'{others} other publisher(s) of /clock: two time sources '
                                    'drive the vehicles apart; holding the clock')
        elif others <= 0 and not self._clock_free.is_set():
            self._clock_free.set()
            self.get_logger().info('the only publisher of /clock again: ticking')
        contested = not self._clock_free.is_set()
        t_ns = self.plants[0].sim_time_ns
        message = (f'{others} other /clock publisher(s): clock held' if contested
                   else f'{len(self.plants)} vehicles ticking')
        values = {'sim_time_s': t_ns * 1e-9, 'vehicles': ' '.join(
            plant.get_namespace() for plant in self.plants),
            'other_clock_publishers': max(others, 0),
            'real_time_factor': self._p['real_time_factor']}
        self._diag_pub.publish(ifc.diagnostics_to_msg(
            Time(nanoseconds=t_ns), self.get_name(),
            ifc.LEVEL_ERROR if contested else ifc.LEVEL_OK, message, values,
            self.get_fully_qualified_name()))

    def _destroy_plants(self):
        for plant in self.plants:
            plant.destroy_node()
        self.plants = []

    def destroy_node(self):
        """Stop the ticks, destroy the vehicles' plants, then this node."""
        self._stop.set()
        self._clock_free.set()
        for plant in self.plants:
            plant.stop_ticks()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._destroy_plants()
        return super().destroy_node()


def main(args=None):
    """Run the world until Ctrl-C or SIGTERM; return the exit status."""
    return run_node(WorldNode, args)
