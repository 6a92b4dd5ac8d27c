"""
Parameters of the package's nodes: declared with a descriptor, changes checked.

Each node declares its parameters with ``declare`` (a descriptor with description,
units, range and read-only flag) and refuses bad run-time changes with ``ChangeChecks``.
"""

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult

from ..control.limits import loosening, LOWER


def declare(node, name, default, description, low=None, high=None, read_only=False,
            constraints=''):
    """
    Declare parameter ``name`` with a descriptor and return its value.

    ``description`` states the units; ``low``/``high`` give the inclusive range of a
    float or integer parameter; ``constraints`` says in words what the range cannot.
    """
    descriptor = ParameterDescriptor(description=description, read_only=read_only,
                                     additional_constraints=constraints)
    if low is not None and isinstance(default, float):
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                              to_value=float(high), step=0.0)]
    elif low is not None and isinstance(default, int) and not isinstance(default, bool):
        descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high),
                                                 step=1)]
    return node.declare_parameter(name, default, descriptor).value


class ChangeChecks:
    """
    An on-set-parameters callback that runs a check per owned parameter.

    Each check takes the new value and returns ``None`` (accept) or the reason to refuse.
    A change of ``use_sim_time`` is refused: the clock a node's plans and timeouts run on
    changes only with a restart. Other parameters without a check are left alone; range,
    type and read-only are already enforced by the descriptors before this runs.
    ``tighten_only`` maps the safety limits to their safer direction (``limits.LOWER`` or
    ``limits.HIGHER``): a change the other way is refused (``limits.loosening``), and the
    descriptor says so (``additional_constraints``).
    """

    def __init__(self, node, checks, on_accepted=None, tighten_only=None):
        self._node = node
        self._checks = checks
        self._on_accepted = on_accepted
        self._tighten_only = dict(tighten_only or {})
        for name, safer in self._tighten_only.items():
            descriptor = node.describe_parameter(name)
            verb = 'lowered' if safer == LOWER else 'raised'
            descriptor.additional_constraints = ' '.join(filter(None, (
                descriptor.additional_constraints,
                f'safety limit: may only be {verb} (tightened) at run time')))
            node.set_descriptor(name, descriptor)
        node.add_on_set_parameters_callback(self)

    def __call__(self, parameters):
        """Refuse the whole change if any owned parameter loosens a limit or fails its check."""
        for parameter in parameters:
            check = self._checks.get(parameter.name)
            reason = None
            if parameter.name == 'use_sim_time' and (
                    parameter.value != self._node.get_parameter('use_sim_time').value):
                reason = 'fixed at start: the clock a node runs on changes only with a restart'
            if parameter.name in self._tighten_only:
                reason = loosening(parameter.name, self._node.get_parameter(parameter.name).value,
                                   parameter.value, self._tighten_only[parameter.name])
            if reason is None and check is not None:
                reason = check(parameter.value)
            if reason is not None:
                return SetParametersResult(successful=False,
                                           reason=f'{parameter.name}: {reason}')
        if self._on_accepted is not None:
            self._on_accepted({p.name: p.value for p in parameters})
        return SetParametersResult(successful=True)
