"""
A managed (lifecycle) node for the nodes that command: the controller and the planner.

``ManagedNode`` is rclpy's ``LifecycleNodeMixin`` over ``LeanNode``, as nav2 and
ros2_control nodes are managed: ``configure``, ``activate``, ``deactivate``, ``cleanup``
through the standard ``lifecycle_msgs`` services. ``autostart`` (read-only, default
true) configures and activates it at the end of its constructor, so ``ros2 run`` flies
without lifecycle calls. Hooks return what to log; one that raises ``ValueError`` fails
the transition. ``active`` says whether the node commands: its topics and services
exist in every state. The ``~/change_state`` service's callback is wrapped so that a
transition not available now is refused instead of raising inside the executor.
"""

from lifecycle_msgs.msg import State
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.lifecycle import LifecycleNodeMixin, TransitionCallbackReturn

from .node_runtime import LeanNode


class ManagedNode(LifecycleNodeMixin, LeanNode):
    """A ``LeanNode`` with the ROS 2 lifecycle; subclasses override the four hooks."""

    def __init__(self, node_name, **kwargs):
        LeanNode.__init__(self, node_name, **kwargs)
        LifecycleNodeMixin.__init__(self)
        self._serve_change_state = self._service_change_state.callback
        self._service_change_state.callback = self._on_change_state
        self._autostart = self.declare_parameter('autostart', True, ParameterDescriptor(
            description='Configure and activate at start (false: wait for lifecycle calls, '
            'e.g. from a manager)', read_only=True, additional_constraints='')).value

    @property
    def lifecycle_state(self):
        """Return the label of the current lifecycle state ('unconfigured', 'active', ...)."""
        return self._state_machine.current_state[1]

    @property
    def active(self):
        """Return whether the node is in the active state, the one that commands."""
        return self._state_machine.current_state[0] == State.PRIMARY_STATE_ACTIVE

    def _on_change_state(self, request, response):
        """
        Answer ``~/change_state``; refuse (``success: false``) a transition not available now.

        rclpy's own handler raises on a transition the state machine does not have from the
        current state (``activate`` while unconfigured, an unknown id): the exception ends
        the executor's spin and the node. Anyone on the graph may call the service, so the
        request is checked against the available transitions first.
        """
        available = {transition[0]: transition[1]
                     for transition in self._state_machine.available_transitions}
        wanted = request.transition.label or available.get(request.transition.id)
        if wanted not in available.values():
            self.get_logger().error(
                f'lifecycle transition {request.transition.label or request.transition.id!r}'
                f' refused: not available from {self.lifecycle_state} (available: '
                f'{", ".join(available.values())})')
            response.success = False
            return response
        return self._serve_change_state(request, response)

    def start_lifecycle(self):
        """Configure and activate now if ``autostart``; call last in the constructor."""
        if self._autostart:
            self.trigger_configure()
            self.trigger_activate()

    def configure(self):
        """Take the parameters into use; return what to log."""
        return 'configured'

    def activate(self):
        """Start commanding; return what to log."""
        return 'active'

    def deactivate(self):
        """Stop commanding; return what to log."""
        return 'inactive: nothing commanded'

    def cleanup(self):
        """Forget the configuration; return what to log."""
        return 'unconfigured'

    def _transition(self, hooks):
        """Run ``hooks`` in order and log what they say; a ``ValueError`` fails the transition."""
        try:
            said = [hook() for hook in hooks]
        except ValueError as error:
            self.get_logger().error(f'lifecycle transition failed: {error}')
            return TransitionCallbackReturn.FAILURE
        for text in said:
            self.get_logger().info(f'lifecycle: {text}')
        self.lifecycle_changed()
        return TransitionCallbackReturn.SUCCESS

    def lifecycle_changed(self):
        """Tell the node's health report about a new state (subclasses publish diagnostics)."""

    def on_configure(self, state):
        """Run the ``configure`` hook."""
        return self._transition([self.configure])

    def on_activate(self, state):
        """Run the ``activate`` hook."""
        return self._transition([self.activate])

    def on_deactivate(self, state):
        """Run the ``deactivate`` hook."""
        return self._transition([self.deactivate])

    def on_cleanup(self, state):
        """Run the ``cleanup`` hook."""
        return self._transition([self.cleanup])

    def on_shutdown(self, state):
        """Leave the state the node was in: deactivate if it was active, then clean up."""
        hooks = {State.PRIMARY_STATE_ACTIVE: [self.deactivate, self.cleanup],
                 State.PRIMARY_STATE_INACTIVE: [self.cleanup]}
        return self._transition(hooks.get(state.state_id, []))
