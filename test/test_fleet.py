"""
The fleet mission: ``subdive mission --depth A B`` over DDS, against the same vehicle alone.

A vehicle flown in a fleet (one world, one clock, a planner and a controller per vehicle
in its namespace) must give the states it gives alone, to the bit, from its plan start
on, whether its planner and controller share one ``vehicle`` process or run as two (flown
from 10 m and 20 m: 260 s and 329 s maneuvers, every tick compared; the 30 m and 60 m
flown before took 378 s and 481 s of lockstep for the same proof). Bad
input is refused in one line, before anything starts; a vehicle whose node cannot start
is named, and every process is stopped.
"""

import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from mission_helpers import domain_id_for, relative_states, ros_environment
import pytest
from subdive_ros.mission import fleet as fleet_module
from subdive_ros.mission import MAX_FLEET, MissionError, read_bag, run_fleet, run_mission

pytestmark = pytest.mark.ros
FLEET_WAITS = {'command_wait_s': fleet_module.FLEET_COMMAND_WAIT_S,
               'plan_wait_s': fleet_module.FLEET_PLAN_WAIT_S}
"""The solo reference waits as a fleet's plants do (the lone plant's 0.5 s and 2 s were
exceeded at a load average of 30: a plan flown from its middle, 40 m off at the end)."""


def run_cli(*arguments, domain_id):
    """Run ``subdive mission`` in a process of its own (DDS on loopback)."""
    return subprocess.run([str(Path(sys.executable).with_name('subdive')), 'mission',
                           *arguments],
                          capture_output=True, text=True, timeout=900.0,
                          env=ros_environment(domain_id))


def test_each_vehicle_of_a_fleet_flies_as_it_does_alone_to_the_bit(tmp_path):
    alone = run_mission(10.0, bag_dir=tmp_path / 'alone', real_time_factor=0.0,
                        domain_id=domain_id_for('test_fleet_alone'), timeout_s=600.0,
                        plant_parameters=FLEET_WAITS)
    assert abs(alone.final_depth_m) < 1e-3, 'the solo reference itself did not surface'
    completed = run_cli('--depth', '10', '20', '--json', '--bag', str(tmp_path / 'fleet'),
                        '--plot', str(tmp_path / 'fleet.png'), '--rtf', '0', '--timeout', '600',
                        domain_id=domain_id_for('test_fleet'))
    assert completed.returncode == 0, completed.stderr
    report = json.loads(completed.stdout)
    vehicles = {vehicle['namespace']: vehicle for vehicle in report['vehicles']}
    assert sorted(vehicles) == ['/sub1', '/sub2']
    assert set(alone.to_dict()) | {'namespace', 'missed_answers'} == set(vehicles['/sub1'])
    for vehicle, depth_m in zip(report['vehicles'], (10.0, 20.0)):
        assert vehicle['depth_m'] == depth_m
        assert abs(vehicle['final_depth_m']) < 1e-3
        assert vehicle['max_abs_u'] <= vehicle['u_max']
        assert sum(vehicle['lost_messages'].values()) == 0, vehicle['lost_messages']
        assert vehicle['missed_answers'] == 0
    mine = relative_states(tmp_path / 'fleet', vehicles['/sub1']['plan_start_s'], '/sub1')
    solo = relative_states(tmp_path / 'alone', alone.plan_start_s)
    end_ns = round((alone.t_f_s + 1.0) * 1e9)
    mine = [state for state in mine if state[0] <= end_ns]
    solo = [state for state in solo if state[0] <= end_ns]
    assert len(solo) > 2500  # t_f of 10 m is about 260 s: every 0.1 s tick of it
    assert mine == solo  # the same floats, tick by tick
    bag = read_bag(tmp_path / 'fleet', decode=())
    for name in ('/sub1', '/sub2'):
        assert {f'{name}/{topic}' for topic in ('depth', 'state', 'u_ref', 'reference',
                                                'plan')} <= set(bag)
    assert Path(tmp_path / 'fleet.png').stat().st_size > 10000


def test_a_fleet_in_one_process_per_vehicle_flies_as_in_two_to_the_bit(tmp_path):
    flown = {}
    for layout in ('separate', 'combined'):
        fleet = run_fleet([10.0, 10.0], bag_dir=tmp_path / layout, real_time_factor=0.0,
                          domain_id=domain_id_for(f'test_fleet_{layout}'), timeout_s=600.0,
                          vehicle_process=layout)
        assert fleet.missed_answers == [0, 0], layout
        flown[layout] = [relative_states(tmp_path / layout, vehicle.plan_start_s, f'/{name}')
                         for name, vehicle in zip(fleet.namespaces, fleet.vehicles)]
        assert all(abs(vehicle.final_depth_m) < 1e-3 for vehicle in fleet.vehicles), layout
        assert all(sum(vehicle.lost_messages.values()) == 0 for vehicle in fleet.vehicles)
    separate, combined = flown['separate'], flown['combined']
    assert all(len(states) > 2500 for states in separate + combined)  # t_f: about 260 s
    end = min(len(states) for states in separate + combined)  # the settle after t_f varies
    assert [states[:end] for states in combined] == [states[:end] for states in separate]
    assert combined[0][:end] == combined[1][:end]  # the same 10 m, whichever vehicle


@pytest.mark.parametrize('arguments, reason', [
    (('--depth', '100', '-5'), 'depth'),
    (('--depth', '100', '200', '--namespace', 'a', 'a'), 'namespace repeated: a'),
    (('--depth', '100', '200', '--namespace', 'a'), '1 namespaces for 2 depths'),
    (('--depth', '100', '--namespace', '9lives'), 'not a ROS name'),
    (('--depth', *['100'] * (MAX_FLEET + 1)), f'1 to {MAX_FLEET}'),
])
def test_bad_fleet_input_gets_one_line_exit_code_2_and_starts_nothing(
        tmp_path, arguments, reason):
    completed = run_cli(*arguments, '--bag', str(tmp_path / 'bag'),
                        domain_id=domain_id_for('test_fleet_bad'))
    assert completed.returncode == 2
    assert len(completed.stderr.strip().splitlines()) == 1, completed.stderr
    assert reason in completed.stderr
    assert not (tmp_path / 'bag').exists()  # the recorder never started


@pytest.mark.parametrize('layout, process', [('separate', 'planner'),
                                             ('combined', 'vehicle')])
def test_a_vehicle_that_cannot_start_is_named_and_every_process_stopped(tmp_path, monkeypatch,
                                                                        layout, process):
    write = fleet_module.fleet_params_file
    started = []

    def broken_second_planner(path, *args):
        write(path, *args)
        with open(path, 'a', encoding='utf-8') as stream:  # the last section wins
            stream.write('/sub2/planner:\n  ros__parameters:\n    u_max: -1.0\n')
        return path

    def recording_start(*args, **kwargs):
        process = start(*args, **kwargs)
        started.append(process)
        return process

    start = fleet_module.start_node
    monkeypatch.setattr(fleet_module, 'fleet_params_file', broken_second_planner)
    monkeypatch.setattr(fleet_module, 'start_node', recording_start)
    with pytest.raises(MissionError, match=f'vehicle /sub2: /sub2/{process} exited') as error:
        run_fleet([100.0, 200.0], domain_id=domain_id_for(f'test_fleet_broken_{layout}'),
                  timeout_s=120.0, log_dir=tmp_path, vehicle_process=layout)
    assert 'PlannerNode: cannot start' in str(error.value)  # the log's last lines
    assert len(started) >= 1 + len(fleet_module.VEHICLE_PROCESSES[layout]) * 2
    for process in started:
        assert process.poll() is not None
        with pytest.raises(ProcessLookupError):
            os.kill(process.pid, 0)


def test_a_depth_one_planner_refuses_fails_the_fleet_at_once_with_its_reason():
    completed = run_cli('--depth', '100', '5000', '--timeout', '300',
                        domain_id=domain_id_for('test_fleet_refused'))
    assert completed.returncode == 1
    assert 'vehicle /sub2: the planner refused the initial depth' in completed.stderr
    assert 'max_operating_depth_m' in completed.stderr or '1500' in completed.stderr


def children_of(pid):
    """Return ``{pid: command line}`` of the live processes whose parent is ``pid``."""
    found = {}
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            parent = int((entry / 'stat').read_text().rpartition(')')[2].split()[1])
            if parent == pid:
                found[int(entry.name)] = (entry / 'cmdline').read_bytes().replace(b'\0', b' ')
        except (OSError, IndexError, ValueError):
            continue  # gone meanwhile
    return found


@pytest.mark.parametrize('depths', [['100'], ['100', '100']], ids=['one', 'fleet'])
def test_a_sigterm_to_the_runner_stops_every_node_it_started(depths):
    runner = subprocess.Popen([str(Path(sys.executable).with_name('subdive')), 'mission',
                               '--depth', *depths, '--rtf', '0'], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True,
                              env=ros_environment(domain_id_for(f'fleet_sigterm_{len(depths)}')))
    try:
        deadline = time.monotonic() + 180.0
        started = {}
        while not any(b'plant_node' in c or b'world_node' in c for c in started.values()):
            assert runner.poll() is None, runner.communicate()
            assert time.monotonic() < deadline, f'the nodes did not start: {started}'
            started.update(children_of(runner.pid))
            time.sleep(0.2)  # a poll of /proc: the runner says nothing until it ends
        runner.send_signal(signal.SIGTERM)
        _, stderr = runner.communicate(timeout=120.0)
    finally:
        if runner.poll() is None:
            runner.kill()
    assert runner.returncode == 128 + signal.SIGTERM, stderr
    assert 'Traceback' not in stderr, stderr
    still = [pid for pid in started if Path(f'/proc/{pid}').exists()
             and b'zombie' not in Path(f'/proc/{pid}/status').read_bytes().lower()]
    assert not still, f'left running: {[started[pid] for pid in still]}'
