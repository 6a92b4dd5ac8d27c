"""``colcon build`` produces the install tree ``ros2 run`` uses; run a node from it."""

from pathlib import Path
import shutil
import signal
import subprocess
import sys

from mission_helpers import domain_id_for, ros_environment
import pytest

pytestmark = pytest.mark.ros
REPO = Path(__file__).resolve().parent.parent
EXECUTABLES = ('planner', 'controller', 'plant', 'recorder', 'world', 'vehicle')
SKIP = ('.venv', '.git', 'build', 'install', 'log', 'out', '.pytest_cache', '__pycache__',
        '*.egg-info')


@pytest.fixture(scope='module')
def install(tmp_path_factory):
    """Build a copy of the package with colcon; return the install base."""
    root = tmp_path_factory.mktemp('colcon')
    shutil.copytree(REPO, root / 'src' / 'subdive_ros', ignore=shutil.ignore_patterns(*SKIP))
    colcon = Path(sys.executable).parent / 'colcon'
    env = ros_environment(domain_id_for('colcon'))
    env['PATH'] = f'{colcon.parent}:{env.get("PATH", "")}'
    result = subprocess.run(
        [str(colcon), 'build', '--base-paths', 'src', '--build-base', 'build',
         '--install-base', 'install', '--event-handlers', 'console_direct-'],
        cwd=root, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return root / 'install'


def test_install_tree_has_what_ros2_run_needs(install):
    prefix = install / 'subdive_ros'
    for name in EXECUTABLES:
        assert (prefix / 'lib' / 'subdive_ros' / name).is_file(), name
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
            / 'subdive_ros').is_file()
    assert (prefix / 'share' / 'subdive_ros' / 'package.xml').is_file()
    configs = {p.name for p in (prefix / 'share' / 'subdive_ros' / 'config').glob('*.yaml')}
    assert {'subdive.yaml', 'fitted_laws.yaml'} <= configs
    assert (prefix / 'share' / 'subdive_ros' / 'launch' / 'subdive.launch.py').is_file()


def test_sourced_setup_finds_the_package_prefix(install):
    code = ('import sys; from ament_index_python.packages import get_package_prefix, '
            'get_package_share_directory; print(get_package_prefix(sys.argv[1])); '
            'print(get_package_share_directory(sys.argv[1]))')
    script = f"source install/setup.sh && python -c '{code}' subdive_ros"
    env = ros_environment(domain_id_for('colcon'))
    env['PATH'] = f'{Path(sys.executable).parent}:{env.get("PATH", "")}'
    result = subprocess.run(['bash', '-c', script], cwd=install.parent, env=env,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    prefix, share = result.stdout.split()
    assert Path(prefix) == install / 'subdive_ros'
    assert Path(share) == install / 'subdive_ros' / 'share' / 'subdive_ros'


def test_an_installed_executable_runs_and_stops_cleanly(install, tmp_path):
    bag = tmp_path / 'bag'
    executable = install / 'subdive_ros' / 'lib' / 'subdive_ros' / 'recorder'
    script = (f'source install/setup.sh && exec {executable} --ros-args '
              f'-p bag_path:={bag} -p topics:="[depth]"')
    env = ros_environment(domain_id_for('colcon_run'))
    env['PATH'] = f'{Path(sys.executable).parent}:{env.get("PATH", "")}'
    process = subprocess.Popen(['bash', '-c', script], cwd=install.parent, env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        for line in process.stdout:
            lines.append(line)
            if 'recording' in line:
                break
        process.send_signal(signal.SIGINT)
        rest, _ = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    output = ''.join(lines) + rest
    assert process.returncode == 0, output
    assert 'Traceback' not in output
    assert (bag / 'metadata.yaml').is_file()
