"""
The launch-free mission runner: the four nodes as processes, one maneuver, a summary.

``run_mission`` flies it, ``run_fleet`` (``fleet``) one vehicle per depth in one world;
``processes`` starts and stops node processes, ``witness``
watches the mission over DDS, ``summary`` reads the bag back, ``plot`` draws it.
Imports ``core``, ``bag``, ``nodes`` and ``studies`` (``read_bag`` is the bag layer's).
"""

from .fleet import FleetSummary, MAX_FLEET, run_fleet
from .plot import plot_bag, plot_mission
from .processes import (config_file, dds_environment, NODES, pick_domain_id, rss_kib, start_node,
                        start_nodes, stop_node, stop_nodes, write_params_file)
from .runner import DEFAULT_REAL_TIME_FACTOR, DEFAULT_TIMEOUT_S, run_mission
from .summary import MissionSummary, state_series
from .witness import MissionError, SpunNode
from ..bag import read_bag

__all__ = [
    'DEFAULT_REAL_TIME_FACTOR', 'DEFAULT_TIMEOUT_S', 'FleetSummary', 'MAX_FLEET',
    'MissionError', 'MissionSummary', 'NODES', 'SpunNode', 'config_file', 'dds_environment',
    'pick_domain_id', 'plot_bag', 'plot_mission', 'read_bag', 'rss_kib', 'run_fleet',
    'run_mission', 'start_node', 'start_nodes', 'state_series', 'stop_node', 'stop_nodes',
    'write_params_file']
