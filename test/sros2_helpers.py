"""
Helpers of the SROS2 tests: the enforced environment, keystores, policies for a setup.

``enforced_environment`` is ``scripts/sros2_env.sh`` (the DDS-Security middleware that
``make sros2`` builds) plus ``ROS_SECURITY_*`` with ``Enforce``; ``make_keystore`` runs
the package's keystore script (sros2's own API) for one domain, as sros2 writes the
domain id into every permission. ``write_policy`` writes the shipped policy set up as
the README says (``ns`` of every profile, the depth source) with the test's observer
enclave added: an operator console that starts maneuvers and watches the vehicle.
"""

import importlib.util
import os
from pathlib import Path
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / 'config' / 'security' / 'policy.xml'
KEYSTORE_SCRIPT = ROOT / 'scripts' / 'subdive_keystore'
ENV_SCRIPT = ROOT / 'scripts' / 'sros2_env.sh'
BUILD_SCRIPT = ROOT / 'scripts' / 'sros2_build.sh'
RECIPE_HEADING = '### SROS2 on a full ROS 2 install'
OBSERVER_ENCLAVE = '/subdive_ros_test/observer'
OBSERVER_NODES = ('fault_probe', 'mission_runner', 'mission_witness')
"""The test's own nodes (``mission_helpers.Probe``, ``MissionWitness``): one enclave."""
OBSERVED_TOPICS = ('plan', 'plan_in_force', 'u_ref', 'reference', 'state', 'depth',
                   'pressure', '/diagnostics', '/clock')
OBSERVER_SERVICES = ('describe_parameters', 'get_parameter_types', 'get_parameters',
                     'get_type_description', 'list_parameters', 'set_parameters',
                     'set_parameters_atomically')
"""The services rclpy gives every node of the observer (``~/<name>``)."""
SENSOR_TOPICS = {'pressure': 'pressure', 'odometry': 'odometry'}
"""What the controller and planner_state_reader read per ``depth_source`` (README)."""


def missing_middleware():
    """Return why the enforced tests cannot run here (``''`` if they can)."""
    result = subprocess.run([str(BUILD_SCRIPT), '--prefix', sys.prefix], capture_output=True,
                            text=True, timeout=120)
    if result.returncode != 0:
        return result.stderr.strip() or 'the DDS-Security middleware is not built: run make sros2'
    if importlib.util.find_spec('sros2') is None:
        return 'sros2 is not installed in the venv: run make sros2'
    return ''


def enforced_environment(keystore, base=None):
    """Return ``base`` (default ``os.environ``) with the DDS-Security middleware, Enforce."""
    env = dict(os.environ if base is None else base, SUBDIVE_VENV=sys.prefix)
    result = subprocess.run(['bash', '-c', f'source {ENV_SCRIPT} && env -0'], env=env,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, f'scripts/sros2_env.sh failed: {result.stderr.strip()}'
    env = dict(item.split('=', 1) for item in result.stdout.split('\0') if '=' in item)
    env.update({'ROS_SECURITY_KEYSTORE': str(keystore), 'ROS_SECURITY_ENABLE': 'true',
                'ROS_SECURITY_STRATEGY': 'Enforce'})
    return env


def run_keystore(*arguments, domain_id):
    """Run ``scripts/subdive_keystore`` with ``arguments`` for ``domain_id``; fail if it fails."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    result = subprocess.run([sys.executable, str(KEYSTORE_SCRIPT), *map(str, arguments)],
                            env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, f'subdive_keystore {arguments[0]}: {result.stderr}'
    return result


def make_keystore(path, policy, domain_id):
    """Create keystore ``path``: every enclave of ``policy``, permissions for ``domain_id``."""
    run_keystore('generate_artifacts', '-k', path, '-p', policy, domain_id=domain_id)
    return Path(path)


def _observer_profile(node):
    profile = ElementTree.Element('profile', ns='/', node=node)
    publish = ElementTree.SubElement(profile, 'topics', publish='ALLOW')
    for topic in ('initial_depth', '/rosout', '/parameter_events'):
        ElementTree.SubElement(publish, 'topic').text = topic
    subscribe = ElementTree.SubElement(profile, 'topics', subscribe='ALLOW')
    for topic in OBSERVED_TOPICS:
        ElementTree.SubElement(subscribe, 'topic').text = topic
    reply = ElementTree.SubElement(profile, 'services', reply='ALLOW')
    for service in OBSERVER_SERVICES:
        ElementTree.SubElement(reply, 'service').text = f'~/{service}'
    return profile


def write_policy(path, namespace='/', depth_source='depth', observer=True, source=POLICY):
    """
    Write ``source`` set up for a vehicle in ``namespace`` reading ``depth_source``.

    As the README says: ``ns`` of every profile is the namespace; with ``pressure`` or
    ``odometry`` the controller and ``planner_state_reader`` subscribe that topic instead
    of ``depth`` and ``state``. With ``observer``, the observer enclave is added.
    """
    tree = ElementTree.parse(source)
    root = tree.getroot()
    for profile in root.iterfind('./enclaves/enclave/profiles/profile'):
        profile.set('ns', namespace)
        if depth_source in SENSOR_TOPICS and profile.get('node') in (
                'controller', 'planner_state_reader'):
            for group in profile.iterfind("topics[@subscribe='ALLOW']"):
                for topic in list(group):
                    if topic.text.strip() in ('depth', 'state'):
                        group.remove(topic)
                ElementTree.SubElement(group, 'topic').text = SENSOR_TOPICS[depth_source]
    if observer:
        enclave = ElementTree.SubElement(root.find('enclaves'), 'enclave',
                                         path=OBSERVER_ENCLAVE)
        profiles = ElementTree.SubElement(enclave, 'profiles')
        for node in OBSERVER_NODES:
            profile = _observer_profile(node)
            profile.set('ns', namespace)
            profiles.append(profile)
    tree.write(path, encoding='UTF-8', xml_declaration=True)
    return Path(path)


def readme_recipe(readme=ROOT / 'README.md'):
    """Return the two ``bash`` blocks of the README's SROS2 recipe: keystore, then nodes."""
    text = readme.read_text(encoding='utf-8')
    section = text[text.index(RECIPE_HEADING):]
    section = section[:section.index('\n#', len(RECIPE_HEADING))]
    blocks = [part.split('\n```', 1)[0] + '\n' for part in section.split('```bash\n')[1:]]
    assert len(blocks) == 2, f'{RECIPE_HEADING}: {len(blocks)} bash blocks, not 2'
    return blocks


def loaded_libraries(pid):
    """Return the paths of the shared libraries process ``pid`` has mapped."""
    with open(f'/proc/{pid}/maps', encoding='ascii') as maps:
        return {line.split()[-1] for line in maps if line.rstrip().endswith('.so')
                or '.so.' in line}
