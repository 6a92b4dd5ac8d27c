"""
The suite never retries a test: a retry that hides a failure is a defect.

colcon-core requires ``pytest-rerunfailures`` (for ``colcon test --retest-until-pass``
only); the Makefile uninstalls it from the venv. A test that fails now and then is a
race to find, not to rerun.
"""

import importlib.util


def test_no_retry_plugin_is_installed_or_loaded(pytestconfig):
    for module in ('pytest_rerunfailures', 'flaky', 'pytest_retry'):
        assert importlib.util.find_spec(module) is None, f'{module} is installed'
    for plugin in ('rerunfailures', 'flaky', 'retry'):
        assert not pytestconfig.pluginmanager.hasplugin(plugin), f'{plugin} is loaded'
