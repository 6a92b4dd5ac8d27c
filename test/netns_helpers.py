"""
Hosts for the several-hosts tests: network namespaces of the test's own, on one switch.

``Hosts`` makes one namespace per host (``ip netns add``, names unique per run) and a
switch namespace with a bridge; each host gets ``eth0`` (a veth whose other end is a port
of the bridge) with an address ``10.213.<run>.<n>/24`` of the test's own, and a multicast
route (``multicast=False``: none, so only unicast discovery can work). Everything is
deleted at exit, in every outcome (``ip netns del``). Nodes started on a host
(``command_prefix``, ``environment``) discover over SUBNET on UDPv4 only, so their
traffic crosses the test's link and nothing else: ``ROS_AUTOMATIC_DISCOVERY_RANGE`` stays
LOCALHOST everywhere outside these namespaces.

``python netns_helpers.py probe`` is the test's node on a host: it prints each
``/diagnostics`` status and each plan as a JSON line, and publishes an ``initial_depth``
for every number it reads on stdin (once the planner and the plant are matched).
"""

import json
import os
from pathlib import Path
import subprocess
import sys
import threading

HOST_ENVIRONMENT = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
                    'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}
"""DDS inside the test's namespaces: subnet discovery, UDP only (no shared memory)."""


def netns_unavailable():
    """Return why network namespaces cannot be made here, or ``''`` if they can."""
    name = f'sdprobe{os.getpid()}'
    try:
        made = subprocess.run(['ip', 'netns', 'add', name], capture_output=True, text=True)
    except OSError as error:
        return f'no ip command: {error}'
    if made.returncode != 0:
        return f'ip netns add failed: {made.stderr.strip()}'
    subprocess.run(['ip', 'netns', 'del', name], check=True)
    return ''


def discovery_server_command(hosts, host, port=11811):
    """
    Return ``(command, environment)`` of Fast DDS's discovery server on ``host``.

    The wheel's ``fast-discovery-server`` needs the venv's libraries on the loader path.
    """
    venv = Path(sys.executable).parents[1]
    libs = [venv / 'lib', *sorted(venv.glob('lib/python3.*/site-packages/ros_fastrtps.libs'))]
    return ([*hosts.on(host), str(venv / 'bin' / 'fast-discovery-server'), '-i', '0',
             '-l', hosts.address[host], '-p', str(port)],
            {'LD_LIBRARY_PATH': ':'.join(str(path) for path in libs)})


def _ip(*arguments):
    subprocess.run(['ip', *arguments], check=True, capture_output=True, text=True)


class Hosts:
    """Namespaces ``names`` on one bridge; ``address[name]``; deleted at exit."""

    def __init__(self, names, tag, multicast=True):
        run = os.getpid() % 250
        self.prefix = f'sd{os.getpid()}{tag}'
        self.names = list(names)
        self.namespace = {name: f'{self.prefix}_{name}' for name in self.names}
        self.address = {name: f'10.213.{run}.{index + 1}' for index, name in
                        enumerate(self.names)}
        self.switch = f'{self.prefix}_switch'
        self.multicast = multicast
        self._made = []

    def __enter__(self):
        """Make the switch, the hosts and their links."""
        try:
            self._add(self.switch)
            _ip('-n', self.switch, 'link', 'add', 'br0', 'type', 'bridge')
            _ip('-n', self.switch, 'link', 'set', 'br0', 'up')
            for index, name in enumerate(self.names):
                host = self.namespace[name]
                self._add(host)
                port = f'port{index}'
                _ip('link', 'add', 'eth0', 'netns', host, 'type', 'veth', 'peer', 'name', port,
                    'netns', self.switch)
                _ip('-n', self.switch, 'link', 'set', port, 'master', 'br0')
                _ip('-n', self.switch, 'link', 'set', port, 'up')
                _ip('-n', host, 'addr', 'add', f'{self.address[name]}/24', 'dev', 'eth0')
                _ip('-n', host, 'link', 'set', 'eth0', 'up')
                if self.multicast:
                    _ip('-n', host, 'route', 'add', '224.0.0.0/4', 'dev', 'eth0')
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def _add(self, namespace):
        _ip('netns', 'add', namespace)
        self._made.append(namespace)
        _ip('-n', namespace, 'link', 'set', 'lo', 'up')

    def __exit__(self, *exc_info):
        """Delete every namespace made (their links go with them)."""
        for namespace in reversed(self._made):
            subprocess.run(['ip', 'netns', 'del', namespace], capture_output=True)
        self._made = []

    def link(self, name, up):
        """Bring host ``name``'s link up or down (``ip link set eth0 up|down``)."""
        _ip('-n', self.namespace[name], 'link', 'set', 'eth0', 'up' if up else 'down')

    def on(self, name):
        """Return the ``command_prefix`` that runs a process on host ``name``."""
        return ('ip', 'netns', 'exec', self.namespace[name])


class ProbeProcess:
    """The probe on a host: its JSON lines kept in order, waited on (never slept)."""

    def __init__(self, hosts, host, domain_id, environment):
        env = dict(os.environ)
        env.update(environment)
        env.update({'ROS_DOMAIN_ID': str(domain_id), 'PYTHONUNBUFFERED': '1'})
        self.process = subprocess.Popen(
            [*hosts.on(host), sys.executable, str(Path(__file__).resolve()), 'probe'],
            env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.lines = []
        self.next_index = 0
        self.condition = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.process.stdout:
            with self.condition:
                self.lines.append(json.loads(line))
                self.condition.notify_all()
        with self.condition:
            self.condition.notify_all()

    def wait(self, what, predicate, timeout_s, after=0):
        """
        Wait until ``predicate(line)`` holds for a line from index ``after`` on; return it.

        ``self.next_index`` is then the index after that line.
        """
        with self.condition:
            seen = after

            def found():
                nonlocal seen
                for index in range(seen, len(self.lines)):
                    if predicate(self.lines[index]):
                        self.next_index = index + 1
                        return self.lines[index]
                seen = len(self.lines)
                return self.process.poll() is not None and 'exited'
            result = self.condition.wait_for(found, timeout_s)
        assert result and result != 'exited', f'timed out or probe exited: {what}'
        return result

    def status(self, hardware_id, key, value=None):
        """Return a predicate: a status of ``hardware_id`` with ``key`` (== ``value``)."""
        return lambda line: (line['kind'] == 'status' and line['hardware_id'] == hardware_id
                             and key in line['values']
                             and (value is None or line['values'][key] == value))

    def send(self, text):
        """Write one line to the probe (an initial depth)."""
        self.process.stdin.write(f'{text}\n')
        self.process.stdin.flush()

    def stop(self):
        """Stop the probe."""
        if self.process.poll() is None:
            self.process.stdin.close()
            try:
                self.process.wait(15.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


def probe_main():
    """Print ``/diagnostics`` and ``plan`` as JSON lines; publish depths read on stdin."""
    import rclpy
    from rclpy.event_handler import PublisherEventCallbacks
    from rclpy.executors import SingleThreadedExecutor
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    from subdive_ros.nodes import interfaces as ifc

    rclpy.init()
    node = rclpy.create_node('host_probe')
    lock = threading.Lock()

    def emit(record):
        with lock:
            print(json.dumps(record), flush=True)

    def on_diagnostics(msg):
        for status in msg.status:
            emit({'kind': 'status', 'hardware_id': status.hardware_id, 'name': status.name,
                  'level': int.from_bytes(status.level, 'little') if isinstance(
                      status.level, bytes) else int(status.level),
                  'values': ifc.diagnostic_values(status),
                  'stamp_ns': ifc.stamp_to_ns(msg.header.stamp)})

    def on_plan(msg):
        fields, start_ns = ifc.msg_to_plan_fields(msg)
        emit({'kind': 'plan', 'start_ns': start_ns, 'duration_s': ifc.plan_duration_s(fields)})

    node.create_subscription(DiagnosticArray, ifc.DIAGNOSTICS_TOPIC, on_diagnostics,
                             ifc.DIAGNOSTICS_QOS)
    node.create_subscription(JointState, ifc.PLAN_TOPIC, on_plan, ifc.LATCHED_QOS)
    matched = threading.Event()

    def on_matched(info):
        if info.current_count >= 2:  # the planner and the plant
            matched.set()

    publisher = node.create_publisher(Float64, ifc.INITIAL_DEPTH_TOPIC, ifc.COMMAND_QOS,
                                      event_callbacks=PublisherEventCallbacks(
                                          matched=on_matched))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    for line in sys.stdin:
        matched.wait(60.0)
        publisher.publish(Float64(data=float(line)))
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == '__main__' and sys.argv[1:] == ['probe']:
    probe_main()
