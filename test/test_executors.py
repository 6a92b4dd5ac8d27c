"""
The executor choice: the lean executor on the rclpy it mirrors, rclpy's own otherwise.

``executor_choice`` is checked on its inputs (the switch, the rclpy version); then one
mission is flown under each executor, every node process told by ``SUBDIVE_EXECUTOR``,
and the two must give the same states to the bit, tick by tick.
"""

from mission_helpers import domain_id_for, relative_states
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from subdive_ros.mission import run_mission
from subdive_ros.runtime import executors
from subdive_ros.runtime.executors import executor_choice, make_executor, rclpy_version
from subdive_ros.runtime.service_desk import ServiceDeskExecutor

MIRRORED = sorted(executors.MIRRORED_RCLPY)[0]
NOTES = {'lean': 'executor: the lean executor (rclpy',
         'stock': "executor: rclpy's SingleThreadedExecutor (SUBDIVE_EXECUTOR=stock)"}
"""What each node process logs of the executor it runs."""


def test_the_installed_rclpy_is_one_the_lean_executor_mirrors():
    assert rclpy_version() in executors.MIRRORED_RCLPY


@pytest.mark.parametrize('environ', [{}, {'SUBDIVE_EXECUTOR': ''},
                                     {'SUBDIVE_EXECUTOR': 'lean'}])
def test_the_lean_executor_runs_by_default_on_a_mirrored_rclpy(environ):
    assert executor_choice(environ, MIRRORED)[:2] == (ServiceDeskExecutor, None)


@pytest.mark.parametrize('version', [MIRRORED, '99.0.0'])
def test_the_switch_runs_the_stock_executor_whatever_the_version(version):
    executor_class, warning, note = executor_choice({'SUBDIVE_EXECUTOR': 'stock'}, version)
    assert (executor_class, warning) == (SingleThreadedExecutor, None)
    assert 'SUBDIVE_EXECUTOR=stock' in note


def test_an_rclpy_it_does_not_mirror_gets_the_stock_executor_and_a_warning_naming_it():
    executor_class, warning, _ = executor_choice({}, '7.1.99')
    assert executor_class is SingleThreadedExecutor
    assert 'rclpy 7.1.99 is not a version the lean executor mirrors' in warning


def test_an_unknown_switch_value_is_refused():
    with pytest.raises(ValueError, match="SUBDIVE_EXECUTOR must be one of lean, stock, not 'x'"):
        executor_choice({'SUBDIVE_EXECUTOR': 'x'}, MIRRORED)


def test_make_executor_warns_on_the_log_when_it_falls_back(monkeypatch, capfd):
    monkeypatch.delenv('SUBDIVE_EXECUTOR', raising=False)
    monkeypatch.setattr(executors, 'MIRRORED_RCLPY', frozenset({'0.0.0'}))
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        executor = make_executor(context=context)
        assert type(executor) is SingleThreadedExecutor
        executor.shutdown()
    finally:
        rclpy.shutdown(context=context)
    logged = capfd.readouterr().err
    assert f'rclpy {rclpy_version()} is not a version the lean executor mirrors' in logged
    assert 'WARN' in logged


@pytest.mark.ros
def test_a_mission_flies_the_same_to_the_bit_under_either_executor(tmp_path, monkeypatch):
    flown = {}
    for choice in ('lean', 'stock'):
        monkeypatch.setenv('SUBDIVE_EXECUTOR', choice)
        logs = tmp_path / f'logs_{choice}'
        result = run_mission(2.0, bag_dir=tmp_path / choice, real_time_factor=0.0,
                             domain_id=domain_id_for(f'test_executors_{choice}'),
                             timeout_s=600.0, log_dir=logs)
        assert abs(result.final_depth_m) < 1e-3, choice
        for name in ('planner', 'controller', 'plant', 'recorder'):
            assert NOTES[choice] in (logs / f'{name}.log').read_text(encoding='utf-8'), name
        end_ns = round((result.t_f_s + 1.0) * 1e9)
        flown[choice] = [state for state in relative_states(tmp_path / choice,
                                                            result.plan_start_s)
                         if state[0] <= end_ns]
    assert len(flown['lean']) > 1400  # t_f of 2 m is about 151 s: every 0.1 s tick of it
    assert flown['stock'] == flown['lean']  # the same floats, tick by tick
