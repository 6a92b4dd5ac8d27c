"""
One vehicle's planner and controller in one process and one executor (``vehicle``).

What a component container does for C++ nodes: the two nodes share one context, so one
DDS participant instead of two, one executor and one Python interpreter
(``bench/bench_fleet.py`` measures both layouts). The nodes are the same ``PlannerNode``
and ``ControllerNode`` as ``planner`` and ``controller`` run, with the same names, so
remaps, namespace (``-r __ns:=/sub1``), ``--params-file`` sections (``/**/planner:``,
``/sub1/controller:``) and ``use_sim_time`` act on each as they do on separate processes.
What differs: a ``-p name:=value`` reaches both nodes (a parameter one of them does not
declare is ignored by it); a node-prefixed ``-p controller:mode:=feedback`` only reaches
a node outside any namespace (rcl matches the bare name against ``/controller``), so in a
namespace a node's own parameters go in a params file. The executor is single-threaded,
as a component container's is: a long plan (``method: search``) delays the controller's
answers meanwhile, and one of them dying ends both; on a real vehicle, where the
controller must outlive a topside planner, run them separately.
"""

from .controller_node import ControllerNode
from .planner_node import PlannerNode
from ..runtime.node_runtime import run_nodes


def main(args=None):
    """Run the vehicle's planner and controller until Ctrl-C or SIGTERM."""
    return run_nodes((PlannerNode, ControllerNode), args)
