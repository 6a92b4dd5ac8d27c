"""
SROS2 enforced: the shipped policy under DDS-Security, each node in its enclave.

Each test runs the case of the same name in ``sros2_enforced.py`` in a pytest process of
its own, with the Fast DDS and rmw_fastrtps that ``make sros2`` builds with the security
plugins (``scripts/sros2_env.sh``), ``ROS_SECURITY_STRATEGY=Enforce``, a domain of the
test's own and the test's nodes in the observer enclave. The wheels' Fast DDS cannot
enforce anything: without that build (or without sros2) the tests skip, saying "run make
sros2", except where ``SUBDIVE_REQUIRE_SROS2`` is set, where they fail.
"""

import os
from pathlib import Path
import subprocess
import sys

import mission_helpers as mh
import pytest
import sros2_helpers as sh

pytestmark = pytest.mark.ros
CASES = Path(__file__).with_name('sros2_enforced.py')
CASE_TIMEOUT_S = 900.0


@pytest.fixture(scope='module')
def middleware():
    """Skip (fail with ``SUBDIVE_REQUIRE_SROS2``) unless ``make sros2`` has built it all."""
    missing = sh.missing_middleware()
    if missing:
        if os.environ.get('SUBDIVE_REQUIRE_SROS2', '').lower() not in ('', '0', 'false', 'no'):
            pytest.fail(f'SUBDIVE_REQUIRE_SROS2: {missing}')
        pytest.skip(missing)


def run_case(name, tmp_path):
    """Run case ``name`` of ``sros2_enforced.py`` under Enforce; fail with its output."""
    env = mh.ros_environment(mh.domain_id_for(f'sros2_{name}'))
    env = sh.enforced_environment(keystore='', base=env)
    env['ROS_SECURITY_ENCLAVE_OVERRIDE'] = sh.OBSERVER_ENCLAVE
    env['PYTHONPATH'] = os.pathsep.join(
        [str(CASES.parent), *filter(None, [env.get('PYTHONPATH')])])
    result = subprocess.run(
        [sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider', '-p', 'no:xdist',
         '--basetemp', str(tmp_path / 'case'), f'{CASES}::{name}'],
        cwd=CASES.parent.parent, env=env, capture_output=True, text=True,
        timeout=CASE_TIMEOUT_S)
    assert result.returncode == 0, f'{name} under Enforce:\n{result.stdout}{result.stderr}'
    assert '1 passed' in result.stdout.splitlines()[-1], result.stdout


def test_the_four_nodes_fly_the_mission_and_the_bag_is_complete(middleware, tmp_path):
    run_case('test_the_four_nodes_fly_the_mission_and_the_bag_is_complete', tmp_path)


def test_a_stranger_without_certificate_or_in_the_recorder_enclave_delivers_no_plan(
        middleware, tmp_path):
    run_case('test_a_stranger_without_certificate_or_in_the_recorder_enclave_delivers_no_plan',
             tmp_path)


def test_a_namespaced_vehicle_on_the_pressure_source_flies_under_its_policy(
        middleware, tmp_path):
    run_case('test_a_namespaced_vehicle_on_the_pressure_source_flies_under_its_policy',
             tmp_path)


def test_the_readme_recipe_runs_as_written(middleware, tmp_path):
    run_case('test_the_readme_recipe_runs_as_written', tmp_path)
