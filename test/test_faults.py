"""
Fault injection over DDS: node processes killed, restarted and signalled mid-maneuver.

Each test starts the node processes (``subdive_ros.mission.start_nodes``) on simulated time
driven by the plant, listens with a probe node of its own (``mission_helpers.Probe``,
private context), injects one fault by process id and asserts on what came over DDS.
Every process a test starts is stopped in every outcome and asserted gone at the end
(``mission_helpers.Pipeline``). No fixed sleeps: every wait is on an event, bounded.
DDS stays on loopback, in a domain of each test's own.
"""

import signal

from mission_helpers import Pipeline, WAIT_S
import numpy as np
import pytest
from subdive_ros.core.model import DepthModel
from subdive_ros.core.plan import held_command, plan_from_fields
from subdive_ros.mission import read_bag

pytestmark = pytest.mark.ros
DEPTH_M = 30.0
"""A short maneuver (t_f about 378 s simulated): fast at a high real-time factor."""
STEP_NS = 100_000_000
STEP_S = 0.1
INTO_MANEUVER_NS = 20_000_000_000
"""Faults are injected once simulated time is this far into the maneuver."""
PACED = 20.0
"""Real-time factor of the tests whose fault must land mid-maneuver despite a restart."""
EXACT = 1e-12


def flown(fields):
    """Return the trajectory a controller flies from a plan's fields."""
    return plan_from_fields(fields, DepthModel()).trajectory


def pipeline(tmp_path, name, real_time_factor, nodes=('plant', 'controller', 'planner'),
             **extra):
    """Return the ``Pipeline`` of a test: the plant at rest at ``DEPTH_M``."""
    overrides = {'plant': {'real_time_factor': float(real_time_factor),
                           'initial_depth_m': DEPTH_M}}
    for node, values in extra.items():
        overrides.setdefault(node, {}).update(values)
    return Pipeline(tmp_path, name, overrides, nodes)


def end_ns(fields, start_ns):
    """Return the simulated time [ns] at which a plan ends."""
    return start_ns + round(fields['t_f'] * 1e9)


def expected_command(trajectory, stamp_ns, start_ns):
    """Return the command a controller holds from tick ``stamp_ns`` of a plan."""
    since_s = (stamp_ns - start_ns) * 1e-9
    if since_s + STEP_S <= 0.0 or since_s >= trajectory.duration_s:
        return 0.0
    return held_command(trajectory, since_s, STEP_S)


@pytest.fixture(scope='module')
def planner_restart(tmp_path_factory):
    """
    Kill the planner (SIGKILL) mid-maneuver, restart it, follow the maneuver to its end.

    Returns what the probe received and the restarted planner's first health report.
    """
    with pipeline(tmp_path_factory.mktemp('planner_restart'), 'faults_planner', PACED) as run:
        run.wait_ready()
        fields, start_ns = run.fly(DEPTH_M)
        finish_ns = end_ns(fields, start_ns)
        run.wait_sim('the maneuver under way', start_ns + INTO_MANEUVER_NS)
        killed = run.kill('planner')
        killed_at = run.probe.mark()
        run.restart('planner')
        # A process started while the machine is loaded (the full suite and more on two
        # cores) was seen to take over 60 s to import and report: bounded, not slept.
        run.wait('the restarted planner to report the plan in force', lambda: run.probe.status(
            'planner', lambda v: 'plan_start_s' in v, after=killed_at) is not None,
            3 * WAIT_S)
        restarted = run.probe.status('planner', lambda v: 'plan_start_s' in v, after=killed_at)
        restarted_ns = run.probe.sim_now_ns()
        run.wait_sim('the end of the maneuver', finish_ns + 1_000_000_000, 3 * WAIT_S)
        with run.probe.condition:
            received = {'plans': list(run.probe.plans), 'u_refs': list(run.probe.u_refs),
                        'references': list(run.probe.references),
                        'final_depth_m': run.probe.states[-1][3]}
    return dict(received, fields=fields, start_ns=start_ns, finish_ns=finish_ns,
                killed=killed, killed_at=killed_at, restarted=restarted,
                restarted_ns=restarted_ns)


def test_planner_killed_mid_maneuver_the_controller_goes_on_with_its_plan(planner_restart):
    run = planner_restart
    fields, start_ns, finish_ns = run['fields'], run['start_ns'], run['finish_ns']
    trajectory = flown(fields)
    assert run['killed'].returncode == -signal.SIGKILL
    assert run['restarted_ns'] < finish_ns, 'the planner restarted after the maneuver'
    assert len(run['plans']) == 1, 'a plan was published after the planner restarted'
    flying = [(stamp, effort) for _, stamp, effort, _ in run['references']
              if start_ns <= stamp < finish_ns]
    assert len(flying) > 0.9 * fields['t_f'] / STEP_S
    errors = [abs(effort - expected_command(trajectory, stamp, start_ns))
              for stamp, effort in flying]
    assert max(errors) <= EXACT
    # u_ref while the planner was down and after: each is the held command of a tick.
    grid = np.sort([expected_command(trajectory, stamp, start_ns) for stamp, _ in flying])
    during = [u for seq, u in run['u_refs'] if seq > run['killed_at'] and u != 0.0]
    assert len(during) > 10
    nearest = np.clip(np.searchsorted(grid, during), 1, grid.size - 1)
    gaps = np.minimum(np.abs(grid[nearest] - during), np.abs(grid[nearest - 1] - during))
    assert np.max(gaps) <= EXACT
    u = np.array([value for _, value in run['u_refs']])
    assert np.all(np.isfinite(u)) and np.max(np.abs(u)) <= fields['u_limit']
    assert abs(run['final_depth_m']) < 1e-3


def test_restarted_planner_knows_the_plan_in_force(planner_restart):
    values = planner_restart['restarted'][5]
    assert float(values.get('plan_start_s', 'nan')) == pytest.approx(
        planner_restart['start_ns'] * 1e-9)


def failsafe_on(values):
    """Tell whether a plant's report says its failsafe commands the vehicle."""
    return values.get('failsafe') in ('stopping', 'holding')


def kill_the_controller_mid_maneuver(run, start_ns):
    """Kill the controller into the maneuver; return the mark and the plant's failsafe report."""
    run.wait_sim('the maneuver under way', start_ns + INTO_MANEUVER_NS)
    run.kill('controller')
    killed_at = run.probe.mark()
    run.wait('the plant to report its failsafe', lambda: run.probe.status(
        'plant', failsafe_on, after=killed_at) is not None)
    return killed_at, run.probe.status('plant', failsafe_on, after=killed_at)


@pytest.fixture(scope='module')
def controller_restart(tmp_path_factory):
    """
    Kill the controller (SIGKILL) mid-maneuver, wait for the plant's failsafe, restart it.

    Returns the plan, the plant's failsafe report, what the restarted controller
    published (``u_refs`` and ``references`` after its start) and the plant's report
    once it has ignored the restarted controller's commands.
    """
    with pipeline(tmp_path_factory.mktemp('controller_restart'), 'faults_controller',
                  PACED) as run:
        run.wait_ready()
        fields, start_ns = run.fly(DEPTH_M)
        killed_at, failsafe_report = kill_the_controller_mid_maneuver(run, start_ns)
        restarted_at = run.probe.mark()
        run.restart('controller')
        run.wait('20 references of the restarted controller', lambda: sum(
            seq > restarted_at for seq, *_ in run.probe.references) >= 20)
        with run.probe.condition:
            u_refs = [item for item in run.probe.u_refs if item[0] > restarted_at]
            references = [item for item in run.probe.references if item[0] > restarted_at]
        run.wait('the plant ignoring the restarted controller', lambda: run.probe.status(
            'plant', lambda v: int(v['commands_ignored_by_failsafe']) > 0,
            after=restarted_at) is not None)
        ignoring = run.probe.status('plant', lambda v: int(v['commands_ignored_by_failsafe']) > 0,
                                    after=restarted_at)
    return {'fields': fields, 'start_ns': start_ns, 'failsafe_report': failsafe_report,
            'ignoring': ignoring, 'u_refs': u_refs, 'references': references}


def test_controller_killed_and_restarted_resumes_at_the_plan_time(controller_restart):
    run = controller_restart
    fields, start_ns = run['fields'], run['start_ns']
    trajectory = flown(fields)
    _, _, _, level, message, values = run['failsafe_report']
    assert message.startswith('failsafe') and level == 1 and failsafe_on(values)
    _, stamp, effort, since_s = run['references'][0]
    assert start_ns < stamp < end_ns(fields, start_ns), 'the restart did not land mid-maneuver'
    assert stamp % STEP_NS == 0
    assert since_s == pytest.approx((stamp - start_ns) * 1e-9, abs=1e-9)
    expected = held_command(trajectory, (stamp - start_ns) * 1e-9, STEP_S)
    assert expected != 0.0
    assert abs(effort - expected) <= EXACT, 'the first reference is not at the plan time'
    for _, stamp, effort, _ in run['references']:
        assert abs(effort - expected_command(trajectory, stamp, start_ns)) <= EXACT
    u = np.array([value for _, value in run['u_refs']])
    assert np.all(np.isfinite(u)) and np.max(np.abs(u)) <= fields['u_limit']


def test_the_failsafe_stays_engaged_and_ignores_a_restarted_controller(controller_restart):
    _, _, _, level, message, values = controller_restart['ignoring']
    assert failsafe_on(values) and message.startswith('failsafe') and level == 1


def test_restarted_controller_commands_0_until_the_plan_then_the_plan_command(
        controller_restart):
    """
    Until the latched plan is delivered it commands the idle 0.

    Read from the u_ref stream alone, in its own order: the first plan command is the
    first non-zero u_ref (the plan's command at the restart is not 0: see the test above).
    Its tick is not in the message; it is found among the ticks near the first reference
    the probe has: the restarted controller's ``u_ref`` and ``reference`` writers each
    match the probe on their own, so either stream may have begun a few ticks later than
    the other (seen with two tests at a time). Every later u_ref is the plan's command at
    a later tick, not always the next one: a controller later than the plant's
    ``command_wait_s`` (0.5 s here) finds the clock a tick on, and its timer skips the
    tick it missed (seen once under load: the second command was the one two ticks on).
    """
    run = controller_restart
    trajectory, start_ns = flown(run['fields']), run['start_ns']
    commands = [u for _, u in run['u_refs']]
    first = next(index for index, u in enumerate(commands) if u != 0.0)

    def is_plan_command(u, tick_ns):
        return u == pytest.approx(held_command(trajectory, (tick_ns - start_ns) * 1e-9, STEP_S),
                                  abs=EXACT, rel=0.0)

    near = run['references'][0][1]
    ticks = [tick for tick in range(near - 30 * STEP_NS, near + 31 * STEP_NS, STEP_NS)
             if is_plan_command(commands[first], tick)]
    assert len(ticks) == 1, f'the first plan command {commands[first]} is the command of ' \
        f'{len(ticks)} ticks near the first reference'
    flown_commands = commands[first:]
    assert len(flown_commands) >= 10
    tick = ticks[0]
    for command in flown_commands[1:]:
        later = (tick + k * STEP_NS for k in range(1, 31))
        tick = next((t for t in later if is_plan_command(command, t)), None)
        assert tick is not None, f'u_ref {command} is no plan command after the one before'


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_signal_mid_maneuver_exits_cleanly_and_the_bag_is_readable(tmp_path, signum):
    bag = tmp_path / 'bag'
    with pipeline(tmp_path, f'faults_{signum.name}', 0.0,
                  ('plant', 'controller', 'planner', 'recorder'),
                  recorder={'bag_path': str(bag), 'status_period_s': 0.2}) as run:
        run.wait_ready()
        fields, start_ns = run.fly(DEPTH_M)
        run.wait_sim('the maneuver under way', start_ns + INTO_MANEUVER_NS)
        assert run.probe.sim_now_ns() < end_ns(fields, start_ns)
        for name in ('recorder', 'planner', 'controller', 'plant'):
            process = run.kill(name, signum)
            output = process.log_path.read_text(encoding='utf-8', errors='replace')
            assert process.returncode == 0, f'{name} exited {process.returncode}:\n{output}'
            assert 'Traceback' not in output, f'{name}:\n{output}'
    assert (bag / 'metadata.yaml').is_file(), 'the bag was not closed'
    topics = read_bag(bag)
    for topic in ('/depth', '/state', '/u_ref', '/reference', '/plan', '/diagnostics'):
        assert len(topics.get(topic, [])) > 0, f'{topic} missing from the bag'


def wait_for_a_fresh_depth(run):
    """Wait until the pipeline runs and the controller reports its depth stream fresh."""
    run.wait_ready()
    run.wait('a fresh depth stream', lambda: run.probe.status(
        'controller', lambda v: v.get('depth_status') == 'fresh') is not None)


def test_controller_reports_a_stale_depth_when_the_depth_stream_stops(tmp_path):
    with pipeline(tmp_path, 'faults_depth_stream', PACED) as run:
        wait_for_a_fresh_depth(run)
        stopped_at = run.probe.mark()
        run.set_parameter('plant', 'publish_period_s', 3600.0)  # the clock goes on
        run.wait('the controller to report a stale depth', lambda: run.probe.status(
            'controller', lambda v: v.get('depth_status') == 'stale',
            after=stopped_at) is not None)
        _, stamp, _, level, message, values = run.probe.status(
            'controller', lambda v: v.get('depth_status') == 'stale', after=stopped_at)
        with run.probe.condition:
            last_depth_ns = run.probe.states[-1][1]  # published with the last depth
        timeout_s = float(values['depth_timeout_s'])
        assert level >= 1 and 'depth stale' in message
        assert timeout_s < float(values['depth_age_s']) <= timeout_s + STEP_S + 1e-9
        assert (stamp - last_depth_ns) * 1e-9 <= timeout_s + 2 * STEP_S + 1e-9
        back_at = run.probe.mark()
        run.set_parameter('plant', 'publish_period_s', STEP_S)
        run.wait('the controller to report the depth back', lambda: run.probe.status(
            'controller', lambda v: v.get('depth_status') == 'fresh',
            after=back_at) is not None)


def test_controller_reports_a_stale_depth_when_the_plant_is_killed(tmp_path):
    with pipeline(tmp_path, 'faults_plant_killed', PACED) as run:
        wait_for_a_fresh_depth(run)
        run.kill('plant')
        killed_at = run.probe.mark()
        timeout_s = 1.0
        # Simulated time stops with the plant: allow the timeout in wall time, generously.
        try:
            run.wait('the controller to report a stale depth', lambda: run.probe.status(
                'controller', lambda v: v.get('depth_status') == 'stale',
                after=killed_at) is not None, timeout=max(10.0, 5 * timeout_s))
        except AssertionError as failure:
            reports = [item[5].get('depth_status') for item in run.probe.statuses
                       if item[0] > killed_at and item[2] == 'controller']
            pytest.fail(f'{failure}\ncontroller depth_status after the kill: {reports}')
