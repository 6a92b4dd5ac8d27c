"""
The SROS2 cases, run by ``test_sros2.py`` in a pytest process of their own, under Enforce.

That process (and every node it starts) loads the DDS-Security middleware of ``make
sros2`` (``scripts/sros2_env.sh``): a process that imported rclpy cannot switch its
middleware. Each case makes a keystore with the package's keystore script for its policy
and domain; each node runs with ``--enclave /subdive_ros/<node>``, the test's own nodes
in the observer enclave (``ROS_SECURITY_ENCLAVE_OVERRIDE``, cleared for the nodes).
Endpoints outside a node's grant fail where they are made, so a node missing a grant
exits at start; a flight to the surface and a complete bag prove every match is granted.
"""

import json
import os
from pathlib import Path
import subprocess
import sys

import mission_helpers as mh
import numpy as np
import pytest
import sros2_helpers as sh
from subdive_ros.control.control_loop import ControlLoop
from subdive_ros.core.model import DepthModel
from subdive_ros.core.plan import plan_from_fields
from subdive_ros.core.planner import replan
from subdive_ros.mission import read_bag, run_mission, start_node
import subdive_ros.mission.runner as mission_runner
import yaml

pytestmark = pytest.mark.ros
DOMAIN_ID = int(os.environ['ROS_DOMAIN_ID'])
PREFIX = Path(os.environ['SUBDIVE_SROS2_PREFIX'])
DEPTH_M = 100.0
STEP_S = 0.1
NODES = ('recorder', 'planner', 'controller', 'plant')
MANEUVER_WAIT_S = 600.0
"""Wall-time bound [s] for a maneuver's 575 s: the lockstep runs as fast as the load lets it."""
BAG_TOPICS = ('depth', 'state', 'u_ref', 'reference', 'plan', 'plan_in_force')


@pytest.fixture(autouse=True)
def enforced(tmp_path, monkeypatch):
    """Check the environment is Enforce with the built middleware; give the case its dir."""
    assert os.environ['ROS_SECURITY_STRATEGY'] == 'Enforce'
    assert os.environ['ROS_SECURITY_ENABLE'] == 'true'
    assert os.environ['ROS_SECURITY_ENCLAVE_OVERRIDE'] == sh.OBSERVER_ENCLAVE
    monkeypatch.chdir(tmp_path)


def keystore_for(tmp_path, monkeypatch, **setup):
    """Make the case's keystore from the policy set up with ``setup``; point ROS at it."""
    policy = sh.write_policy(tmp_path / 'policy.xml', **setup)
    keystore = sh.make_keystore(tmp_path / 'keystore', policy, DOMAIN_ID)
    monkeypatch.setenv('ROS_SECURITY_KEYSTORE', str(keystore))
    return keystore


def enclave_arguments(name, namespace=None):
    """Return the ``--ros-args`` of node ``name``: its enclave, and its namespace if any."""
    remap = ('-r', f'__ns:={namespace}') if namespace else ()
    return (*remap, '--enclave', f'/subdive_ros/{name}')


def enclaved_start_node(name, *args, ros_args=(), environment=None, **kwargs):
    """``start_node`` with the node in its own enclave (the override cleared)."""
    environment = {**(environment or {}), 'ROS_SECURITY_ENCLAVE_OVERRIDE': ''}
    return start_node(name, *args, ros_args=(*ros_args, *enclave_arguments(name)),
                      environment=environment, **kwargs)


def assert_secure_middleware(pid):
    """Assert that process ``pid`` runs the built Fast DDS and rmw, not the wheels'."""
    libraries = sh.loaded_libraries(pid)
    fast_dds = {path for path in libraries if 'libfastrtps.so' in path}
    rmw = {path for path in libraries if 'librmw_fastrtps_cpp.so' in path}
    assert fast_dds == {str(PREFIX / 'lib' / 'libfastrtps.so.2.14.5')}, fast_dds
    assert rmw == {str(PREFIX / 'lib' / 'librmw_fastrtps_cpp.so')}, rmw


def assert_bag_complete(bag, start_s, t_f_s, topics, state_topic):
    """Assert ``bag`` holds ``topics`` and a ``state_topic`` sample of every maneuver tick."""
    assert set(topics) <= set(bag), f'missing from the bag: {set(topics) - set(bag)}'
    times = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
                      for _, _, m in bag[state_topic]])
    ticks = np.round(times / STEP_S).astype(int)
    start = int(np.ceil(start_s / STEP_S - 1e-6))
    end = int(np.floor((start_s + t_f_s) / STEP_S))
    window = ticks[(ticks >= start) & (ticks <= end)]
    assert ticks[0] <= start and ticks[-1] >= end
    assert np.all(np.diff(window) == 1), 'a state tick is missing or repeated in the bag'


def test_the_four_nodes_fly_the_mission_and_the_bag_is_complete(tmp_path, monkeypatch):
    keystore_for(tmp_path, monkeypatch)
    monkeypatch.setattr(mission_runner, 'start_node', enclaved_start_node)
    summary = run_mission(DEPTH_M, bag_dir=tmp_path / 'bag', real_time_factor=0.0,
                          domain_id=DOMAIN_ID, log_dir=tmp_path / 'logs', timeout_s=600.0)
    assert abs(summary.final_depth_m) < 1e-3
    assert summary.lost_messages == {'/depth': 0, '/state': 0, '/u_ref': 0, '/reference': 0,
                                     '/plan': 0}
    assert summary.bag_counts['/plan'] == 1
    assert summary.bag_counts['/reference'] == summary.received_counts['/reference']
    bag = read_bag(tmp_path / 'bag')
    assert set(bag) == {'/depth', '/state', '/u_ref', '/reference', '/plan', '/plan_in_force',
                        '/diagnostics'}
    assert_bag_complete(bag, summary.plan_start_s, summary.t_f_s, tuple(bag), '/state')
    mh.assert_gone(summary.node_pids)


class EnclavedPipeline(mh.Pipeline):
    """``mission_helpers.Pipeline`` with each node in its enclave, in ``namespace``."""

    def __init__(self, tmp_path, name, overrides, namespace=None, **kwargs):
        super().__init__(tmp_path, name, overrides, **kwargs)
        self.domain_id = DOMAIN_ID
        self.namespace = namespace
        if namespace:
            self.params_file = _namespaced(self.params_file)

    def __enter__(self):
        """Start the probe (observer enclave, the namespace) and the enclaved nodes."""
        self.probe = mh.Probe(self.domain_id, self.topics)
        self.probe.namespace = self.namespace
        self.probe.__enter__()
        try:
            for name in self.nodes:
                self.live[name] = start_node(
                    name, self.params_file, self.domain_id, self.log_dir,
                    ros_args=enclave_arguments(name, self.namespace),
                    environment={'ROS_SECURITY_ENCLAVE_OVERRIDE': ''})
                self.started.append((name, self.live[name]))
        except BaseException:
            self.close()
            raise
        return self


def _namespaced(params_file):
    """Rename the sections of a params file to ``/**/<node>``: they reach namespaced nodes."""
    params = yaml.safe_load(params_file.read_text(encoding='utf-8'))
    renamed = {(name if name.startswith('/') else f'/**/{name}'): values
               for name, values in params.items()}
    params_file.write_text(yaml.safe_dump(renamed, sort_keys=False), encoding='utf-8')
    return params_file


STRANGER = r"""
import json, sys, threading
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.time import Time
from sensor_msgs.msg import JointState
from subdive_ros.nodes import interfaces as ifc

rclpy.init()
node = rclpy.create_node('stranger', start_parameter_services=False, enable_rosout=False,
                         parameter_overrides=[rclpy.parameter.Parameter(
                             'start_type_description_service', value=False)])
try:
    plans = node.create_publisher(JointState, ifc.PLAN_TOPIC, ifc.LATCHED_QOS)
    print('up', flush=True)
except Exception as error:
    plans = None
    print('refused', str(error).splitlines()[0], flush=True)
order = json.loads(sys.stdin.readline())
message = ifc.plan_to_msg(order['fields'], Time(nanoseconds=order['start_ns']))
sent = [0]

def send():
    plans.publish(message)
    sent[0] += 1
    if sent[0] == 1:
        print('published', flush=True)

if plans is not None:
    node.create_timer(0.2, send)
executor = SingleThreadedExecutor()
executor.add_node(node)

def spin():
    try:
        executor.spin()
    except ExternalShutdownException:
        pass

spinner = threading.Thread(target=spin)
spinner.start()
sys.stdin.read()
rclpy.shutdown()
spinner.join()
print('sent', sent[0], flush=True)
"""
"""
A stranger: node ``stranger``, a ``plan`` publisher (if its participant may make one) that
publishes the plan it reads on stdin every 0.2 s until stdin closes, then says how often.
"""


def _stranger_replan(fields, start_ns, now_ns):
    """Return a replan to 300 m, 60 s from ``now_ns``, that a controller would fly."""
    trajectory = plan_from_fields(fields, DepthModel()).trajectory
    switch = replan(trajectory, (now_ns - start_ns) * 1e-9 + 60.0, 300.0)
    switch_ns = start_ns + round(switch.switch_after_start_s * 1e9)
    loop = ControlLoop(DepthModel(), round(0.1 * 1e9))
    assert loop.offer_plan(fields, start_ns) == 'in force'
    assert loop.offer_plan(switch.plan.to_fields(), switch_ns) == 'pending'
    return switch.plan.to_fields(), switch_ns


def _first_word_said(process):
    """Return the stranger's first line of its own (Fast DDS logs to stdout too), split."""
    for line in process.stdout:
        words = line.split()
        if words and words[0] in ('up', 'refused'):
            return words
    return []


def _start_stranger(environment):
    return subprocess.Popen([sys.executable, '-c', STRANGER], env=environment, text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)


def test_a_stranger_without_certificate_or_in_the_recorder_enclave_delivers_no_plan(
        tmp_path, monkeypatch):
    keystore_for(tmp_path, monkeypatch)
    overrides = {'plant': {'real_time_factor': 50.0, 'initial_depth_m': DEPTH_M}}
    plain = dict(os.environ, ROS_SECURITY_ENABLE='false', ROS_SECURITY_KEYSTORE='')
    recorder = dict(os.environ, ROS_SECURITY_ENCLAVE_OVERRIDE='/subdive_ros/recorder')
    with EnclavedPipeline(tmp_path, 'sros2_strangers', overrides) as run:
        strangers = {'without a certificate': _start_stranger(plain),
                     'in the recorder enclave': _start_stranger(recorder)}
        try:
            said = {name: _first_word_said(process) for name, process in strangers.items()}
            assert said['without a certificate'] == ['up'], said
            assert said['in the recorder enclave'][0] == 'refused', said
            run.wait_ready()
            for name, process in run.live.items():
                assert_secure_middleware(process.pid)
            assert_secure_middleware(os.getpid())
            fields, start_ns = run.fly(DEPTH_M)
            finish_ns = start_ns + round(fields['t_f'] * 1e9)
            run.wait_sim('the maneuver under way', start_ns + 30_000_000_000)
            their_fields, their_start_ns = _stranger_replan(fields, start_ns,
                                                            run.probe.sim_now_ns())
            order = json.dumps({'fields': their_fields, 'start_ns': their_start_ns}) + '\n'
            for process in strangers.values():
                process.stdin.write(order)
                process.stdin.flush()
            assert strangers['without a certificate'].stdout.readline().strip() == 'published'
            run.wait_sim('the end of the maneuver', finish_ns + 1_000_000_000,
                         timeout=MANEUVER_WAIT_S)
            publishers = {info.node_name for info in
                          run.probe.node.get_publishers_info_by_topic('plan')}
            nodes = [name for name, _ in run.probe.node.get_node_names_and_namespaces()]
        finally:
            for process in strangers.values():
                process.stdin.close()
            outcome = {name: process.stdout.read().split()
                       for name, process in strangers.items()}
            codes = {name: process.wait(mh.WAIT_S) for name, process in strangers.items()}
        assert codes == dict.fromkeys(strangers, 0), codes
        sent = int(outcome['without a certificate'][-1])
        assert sent >= 2, f'the stranger without a certificate published {sent} plans'
        assert publishers == {'planner'}, f'plan publishers in the graph: {publishers}'
        assert nodes.count('stranger') == 1, f'not one stranger in the graph: {nodes}'
        reports = [item for item in run.probe.statuses if item[2] == 'controller']
        last = reports[-1][5]
        assert last['untrusted_plans'] == '0' and last['refused_plans'] == '0', last
        assert last['plan_start_s'] == repr(start_ns * 1e-9), 'the plan in force changed'
        assert '/stranger' not in last['second_commanders'], last['second_commanders']
        assert [plan for _, plan, _ in run.probe.plans] == [fields], 'another plan came'
        assert abs(run.probe.states[-1][3]) < 1e-3, 'the vehicle did not surface on its plan'


def test_a_namespaced_vehicle_on_the_pressure_source_flies_under_its_policy(
        tmp_path, monkeypatch):
    keystore_for(tmp_path, monkeypatch, namespace='/sub1', depth_source='pressure')
    overrides = {'plant': {'real_time_factor': 50.0, 'initial_depth_m': DEPTH_M},
                 'planner': {'depth_source': 'pressure'},
                 'controller': {'depth_source': 'pressure'},
                 'recorder': {'bag_path': str(tmp_path / 'bag'), 'status_period_s': 0.1}}
    with EnclavedPipeline(tmp_path, 'sros2_sub1', overrides, namespace='/sub1',
                          nodes=NODES) as run:
        run.wait_ready()
        for process in run.live.values():
            assert_secure_middleware(process.pid)
        fields, start_ns = run.fly(DEPTH_M)
        finish_ns = start_ns + round(fields['t_f'] * 1e9)
        run.wait_sim('the end of the maneuver', finish_ns + 1_000_000_000,
                     timeout=MANEUVER_WAIT_S)
        assert abs(run.probe.states[-1][3]) < 1e-3, 'the vehicle did not surface'
        values = run.probe.last_values('controller')
        assert values['depth_source'] == 'pressure', values
        assert values['untrusted_plans'] == '0', values
    bag = read_bag(tmp_path / 'bag')
    assert_bag_complete(bag, start_ns * 1e-9, fields['t_f'],
                        tuple(f'/sub1/{topic}' for topic in BAG_TOPICS), '/sub1/state')


ROS2_SHIM = r"""
set -e
ros2() {
  case "$1 $2" in
    'pkg prefix') "$SUBDIVE_PYTHON" -c 'import sys
from ament_index_python.packages import get_package_prefix
print(get_package_prefix(sys.argv[1]))' "$3" ;;
    'run '*) local exe; exe=$(ros2 pkg prefix "$2")/lib/$2/$3; shift 3; "$exe" "$@" ;;
    'security '*) shift; "$SUBDIVE_PYTHON" "$SUBDIVE_KEYSTORE" "$@" ;;
    *) echo "ros2 $1 $2: not on this machine" >&2; return 1 ;;
  esac
}
source "$SUBDIVE_INSTALL/setup.sh"
"""
"""
``ros2`` where there is none: ``pkg prefix`` and ``run`` look the package up in the ament
index, as ros2cli does, in a colcon install of the package; ``security`` is the package's
keystore script.
"""


def _colcon_install(root):
    """Build the package with colcon into ``root/install`` (as a user does); return it."""
    import shutil
    shutil.copytree(sh.ROOT, root / 'src' / 'subdive_ros', ignore=shutil.ignore_patterns(
        '.venv', '.git', 'build', 'install', 'log', 'out', '.pytest_cache', '__pycache__',
        '*.egg-info'))
    colcon = Path(sys.executable).parent / 'colcon'
    env = dict(os.environ, PATH=f'{colcon.parent}:{os.environ["PATH"]}')
    result = subprocess.run(
        [str(colcon), 'build', '--base-paths', 'src', '--build-base', 'build',
         '--install-base', 'install', '--event-handlers', 'console_direct-'],
        cwd=root, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return root / 'install'


def _node_pids(pid):
    """Return the pids of the node processes (``lib/subdive_ros/<node>``) under ``pid``."""
    found, todo = [], [pid]
    while todo:
        parent = todo.pop()
        with open(f'/proc/{parent}/task/{parent}/children', encoding='ascii') as children:
            todo.extend(int(child) for child in children.read().split())
        with open(f'/proc/{parent}/cmdline', 'rb') as cmdline:
            if b'/lib/subdive_ros/' in cmdline.read():
                found.append(parent)
    return found


class RecipePipeline(mh.Pipeline):
    """The probe (observer enclave) and the four nodes, started by the recipe's shell."""

    def __init__(self, tmp_path, script, environment):
        super().__init__(tmp_path, 'sros2_recipe', {}, nodes=NODES)
        self.domain_id = DOMAIN_ID
        self.script, self.environment = script, environment

    def __enter__(self):
        """Start the probe, then the recipe's nodes block in a session of its own."""
        self.probe = mh.Probe(self.domain_id, self.topics).__enter__()
        log_path = self.log_dir / 'recipe.log'
        try:
            with open(log_path, 'w', encoding='utf-8') as log:
                process = subprocess.Popen(['bash', '-c', self.script], env=self.environment,
                                           stdout=log, stderr=subprocess.STDOUT,
                                           stdin=subprocess.DEVNULL, start_new_session=True)
        except BaseException:
            self.close()
            raise
        process.log_path = log_path
        self.live['recipe'] = process
        return self

    def close(self):
        """
        SIGTERM to the recipe's nodes, whose shell then ends; then stop the probe.

        SIGTERM, not SIGINT: a non-interactive shell starts its background jobs with
        SIGINT ignored. The session is killed if the shell is not done in time.
        """
        import signal
        process = self.live.pop('recipe', None)
        nodes = {}
        if process is not None:
            nodes = {f'node {pid}': pid for pid in _node_pids(process.pid)}
            for pid in nodes.values():
                os.kill(pid, signal.SIGTERM)
            try:
                process.wait(mh.WAIT_S)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait(mh.WAIT_S)
        super().close()
        mh.assert_gone(nodes)


def test_the_readme_recipe_runs_as_written(tmp_path, monkeypatch):
    install = _colcon_install(tmp_path / 'colcon')
    home = tmp_path / 'home'
    home.mkdir()
    env = dict(os.environ, HOME=str(home), SUBDIVE_PYTHON=sys.executable,
               SUBDIVE_KEYSTORE=str(sh.KEYSTORE_SCRIPT), SUBDIVE_INSTALL=str(install),
               ROS_SECURITY_ENCLAVE_OVERRIDE='', ROS_SECURITY_KEYSTORE='',
               ROS_SECURITY_ENABLE='', ROS_SECURITY_STRATEGY='')
    keystore_block, nodes_block = sh.readme_recipe()
    result = subprocess.run(['bash', '-c', ROS2_SHIM + keystore_block], env=env,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    keystore = home / 'subdive_keystore'
    observer = sh.write_policy(tmp_path / 'observer.xml')
    sh.run_keystore('create_enclave', keystore, sh.OBSERVER_ENCLAVE, domain_id=DOMAIN_ID)
    sh.run_keystore('create_permission', keystore, sh.OBSERVER_ENCLAVE, observer,
                    domain_id=DOMAIN_ID)
    monkeypatch.setenv('ROS_SECURITY_KEYSTORE', str(keystore))
    with RecipePipeline(tmp_path, ROS2_SHIM + nodes_block, env) as run:
        run.wait_ready()
        pids = _node_pids(run.live['recipe'].pid)
        assert len(pids) == len(NODES), f'node processes of the recipe: {pids}'
        for pid in pids:
            assert_secure_middleware(pid)
        fields, start_ns = run.fly(DEPTH_M)
        finish_ns = start_ns + round(fields['t_f'] * 1e9)
        run.wait_sim('the end of the maneuver', finish_ns + 1_000_000_000,
                     timeout=MANEUVER_WAIT_S)
        assert abs(run.probe.states[-1][3]) < 1e-3, 'the vehicle did not surface'
    bags = sorted(tmp_path.glob('subdive_*'))
    assert len(bags) == 1, bags
    assert_bag_complete(read_bag(bags[0]), start_ns * 1e-9, fields['t_f'],
                        tuple(f'/{topic}' for topic in BAG_TOPICS), '/state')
