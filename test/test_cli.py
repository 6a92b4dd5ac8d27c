"""The ``subdive`` console script: reports, JSON, and one-line refusals with exit code 2."""

import json
import os
from pathlib import Path
import subprocess
import sys

import pytest

SUBDIVE = Path(sys.executable).with_name('subdive')


def run(*arguments):
    """Run the installed console script; return the completed process."""
    environment = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    return subprocess.run([str(SUBDIVE), *arguments], capture_output=True, text=True,
                          timeout=300, env=environment, check=False)


def run_json(*arguments):
    """Run with ``--json``; return the parsed object (and check it ran cleanly)."""
    completed = run(*arguments, '--json')
    assert completed.returncode == 0, completed.stderr
    return json.loads(completed.stdout)


def test_plan_json_has_what_a_user_needs():
    report = run_json('plan', '--depth', '100', '--method', 'search')
    assert report['method'] == 'search'
    assert report['t_f'] < 580.0
    assert len(report['coefficients']) == 7
    assert report['max_abs_u'] <= 2.5e-5
    assert report['k'] * report['t_f'] == pytest.approx(0.435, abs=0.01)


def test_plan_outside_the_fitted_range_says_it_searched():
    report = run_json('plan', '--depth', '50')
    assert report['method'] == 'search'
    assert 'outside the fitted range' in report['note']


def test_plan_human_output_is_readable():
    completed = run('plan', '--depth', '300')
    assert completed.returncode == 0
    assert 't_f' in completed.stdout and 'C_7' in completed.stdout


def test_simulate_reaches_the_surface_and_plots(tmp_path):
    plot = tmp_path / 'sim.png'
    report = run_json('simulate', '--depth', '100', '--linear', '--plot', str(plot))
    assert abs(report['feedforward']['final_depth_error']) < 1e-3
    assert report['linear']['surfacing_time'] > report['plan']['t_f']
    assert plot.stat().st_size > 10_000


def test_montecarlo_reports_table_1_statistics(tmp_path):
    plot = tmp_path / 'mc.png'
    report = run_json('montecarlo', '--runs', '20', '--seed', '3', '--plot', str(plot))
    assert report['runs'] == 20
    assert abs(report['depth_error_m']['max']) < 7e-4
    assert abs(report['depth_error_m']['min']) < 7e-4
    assert report['runs_over_u_max'] == 0
    assert plot.stat().st_size > 10_000


def test_fit_reports_both_laws():
    report = run_json('fit', '--depths', '100', '400', '1000')
    assert 0.3 < report['t_f_law']['exponent'] < 0.45
    assert len(report['rows']) == 3


def test_bound_and_compare_report_the_physical_limit(tmp_path):
    bound = run_json('bound', '--depth', '100')
    assert 500.0 < bound['bound_t_f'] < 530.0
    assert len(bound['switch_times']) == 2
    plot = tmp_path / 'compare.png'
    report = run_json('compare', '--depths', '100', '--sweep', '2.5e-6', '1e-5',
                      '--plot', str(plot))
    row = report['rows'][0]
    assert row['bound_s'] == pytest.approx(bound['bound_t_f'], rel=1e-9)
    assert row['min_time_ratio'] <= 1.02 < row['exponential_ratio']
    assert report['rate_limit_sweep'][1]['gap_s'] < report['rate_limit_sweep'][0]['gap_s']
    assert plot.stat().st_size > 10_000


def test_replan_in_flight_has_no_command_step():
    report = run_json('replan', '--depth', '300', '--new-target', '150', '--margin', '0')
    assert report['command_jump'] < 1e-12
    assert report['switch_time'] >= 0.4 * report['first_t_f']
    assert report['max_abs_u'] <= 2.5e-5


def test_plan_min_time_method():
    report = run_json('plan', '--depth', '100', '--method', 'min-time')
    assert report['method'] == 'min-time' and report['k'] is None
    assert report['t_f'] < 530.0 and report['max_abs_u'] <= 2.5e-5


@pytest.mark.parametrize('arguments', [
    ('plan', '--depth', '-5'), ('plan', '--depth', 'nan'), ('plan', '--depth', 'inf'),
    ('plan', '--depth', '1e9'), ('plan', '--depth', 'deep'), ('plan',),
    ('plan', '--depth', '100', '--method', 'guess'), ('plan', '--depth', '100', '--margin', '1'),
    ('search', '--depth', '0'), ('fit', '--depths', '-100'),
    ('simulate', '--depth', '100', '--rate', '-1'), ('montecarlo', '--runs', '0'),
    ('montecarlo', '--min-depth', '500', '--max-depth', '100'), ('nonsense',), (),
    ('bound', '--depth', 'nan'), ('compare', '--rate-limit', '0'),
    ('replan', '--switch-fraction', '1.5'), ('montecarlo', '--robustness', '--gauge-noise', '-1'),
])
def test_bad_arguments_get_one_line_and_exit_code_2(arguments):
    completed = run(*arguments)
    assert completed.returncode == 2
    assert len(completed.stderr.strip().splitlines()) == 1, completed.stderr
    assert 'Traceback' not in completed.stderr


def test_a_start_with_no_admissible_maneuver_is_reported_not_crashed():
    completed = run('plan', '--depth', '2', '--start-velocity', '-1', '--method', 'search')
    assert completed.returncode == 1
    assert 'no admissible maneuver' in completed.stderr
    assert 'Traceback' not in completed.stderr


def test_a_mission_into_an_existing_bag_is_refused_before_starting_anything(tmp_path):
    completed = run('mission', '--bag', str(tmp_path))
    assert completed.returncode == 2
    assert completed.stderr.strip() == f'subdive mission: error: bag directory {tmp_path} ' \
                                       'exists already'


def test_version_matches_the_package_metadata():
    import re

    from subdive_ros import __version__
    completed = run('--version')
    assert completed.returncode == 0
    assert completed.stdout.strip() == f'subdive {__version__}'
    repo = Path(__file__).resolve().parents[1]
    package_xml = (repo / 'package.xml').read_text(encoding='utf-8')
    assert re.search(r'<version>(.*)</version>', package_xml).group(1) == __version__
    setup_py = (repo / 'setup.py').read_text(encoding='utf-8')
    assert re.search(r"version='(.*)'", setup_py).group(1) == __version__


@pytest.mark.parametrize('command', [(), ('plan',), ('mission',), ('montecarlo',)])
def test_help_has_no_docstring_markup(command):
    completed = run(*command, '--help')
    assert completed.returncode == 0
    assert '``' not in completed.stdout and 'usage: subdive' in completed.stdout


def test_plan_plot_draws_the_reference(tmp_path):
    path = tmp_path / 'plan.png'
    report = run_json('plan', '--depth', '100', '--method', 'min-time', '--plot', str(path))
    assert report['plot'] == str(path)
    assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and path.stat().st_size > 20000


SWITCH_STATE = ('--depth', '233.932', '--target-depth', '150', '--start-velocity', '-0.5598',
                '--start-acceleration', '-2.1177e-03')


def test_plan_min_time_from_a_switch_state_with_its_command_and_rebuild_from_fields():
    import math
    from subdive_ros.core.min_time import time_optimal_bound
    from subdive_ros.core.model import DepthModel
    from subdive_ros.core.plan import plan_from_fields
    from subdive_ros.core.search import ManeuverRequest
    report = run_json('plan', *SWITCH_STATE, '--start-u', '-2.5E-05', '--method', 'min-time')
    fields = report['fields']
    assert fields['knot_u_0'] == -2.5e-5 and fields['start_acceleration'] == -2.1177e-3
    rebuilt = plan_from_fields({k: math.nan if v is None else v for k, v in fields.items()},
                               DepthModel())
    assert rebuilt.method == 'min-time'
    assert rebuilt.to_fields() == fields
    assert rebuilt.trajectory.duration_s == report['t_f']
    bound = time_optimal_bound(ManeuverRequest(233.932, 150.0, -0.5598, -2.1177e-3))
    assert report['t_f'] <= 1.10 * bound.total_time_s  # u0 = -u_max against a + first pulse


def test_plan_fields_of_the_exponential_family_rebuild_too():
    import math
    from subdive_ros.core.model import DepthModel
    from subdive_ros.core.plan import plan_from_fields
    for extra in ((), ('--start-u', '1.54e-8')):
        report = run_json('plan', *SWITCH_STATE, *extra, '--method', 'search')
        fields = report['fields']
        rebuilt = plan_from_fields({k: math.nan if v is None else v for k, v in fields.items()},
                                   DepthModel())
        again = {k: None if math.isnan(v) else v for k, v in rebuilt.to_fields().items()}
        assert again == fields
        assert rebuilt.trajectory.duration_s == report['t_f']


@pytest.mark.parametrize('start_u', ['2.6e-5', '-2.6e-05', '-3E-5'])
def test_a_start_command_beyond_the_limit_gets_one_line_and_exit_code_2(start_u):
    completed = run('plan', '--depth', '100', '--start-u', start_u, '--method', 'min-time')
    assert completed.returncode == 2, completed.stderr
    assert completed.stderr.strip().splitlines() == [
        f'subdive plan: error: start u {float(start_u)!r} is beyond the limit 2.5e-05']


def test_a_min_time_start_with_no_admissible_maneuver_gets_one_line_and_exit_code_1():
    completed = run('plan', '--depth', '2', '--start-velocity', '-1e+0', '--start-u',
                    '-2.5e-5', '--method', 'min-time')
    assert completed.returncode == 1
    assert len(completed.stderr.strip().splitlines()) == 1
    assert 'no admissible maneuver' in completed.stderr


@pytest.mark.parametrize('arguments, value', [
    (('plan', '--depth', '100', '--start-acceleration', '-2.1e-03'), -2.1e-3),
    (('search', '--depth', '100', '--start-velocity', '-1.5E-2'), -1.5e-2),
    (('simulate', '--depth', '100', '--start-acceleration', '-2e-4'), -2e-4),
    (('bound', '--depth', '100', '--start-u', '-1.0e-05'), -1e-5),
])
def test_negative_numbers_in_scientific_notation_are_values(arguments, value):
    from subdive_ros.cli.commands import build_parser
    args = build_parser().parse_args(list(arguments))
    assert value in (args.start_acceleration, args.start_velocity, args.start_u)


@pytest.mark.parametrize('arguments, reason', [
    (('fit', '--depths', '-1e2'), 'depth -100 m is not in'),
    (('montecarlo', '--min-depth', '-1.0e+2'), 'depth -100 m is not in'),
    (('replan', '--new-target', '-5e1'), 'target depth -50 m is not in'),
    (('compare', '--rate-limit', '-2.5e-6'), '-2.5e-06 is not > 0'),
    (('mission', '--depth', '-1e2'), 'depth -100 m is not in'),
])
def test_every_subcommand_reads_a_negative_number_as_a_value_and_says_what_is_wrong(
        arguments, reason):
    completed = run(*arguments)
    assert completed.returncode == 2
    assert reason in completed.stderr and 'expected one argument' not in completed.stderr


def test_mission_depth_source_is_parsed_and_an_unknown_one_refused():
    from subdive_ros.cli.commands import build_parser
    assert build_parser().parse_args(['mission', '--depth-source', 'pressure']).depth_source == (
        'pressure')
    completed = run('mission', '--depth-source', 'sonar')
    assert completed.returncode == 2 and "invalid choice: 'sonar'" in completed.stderr
