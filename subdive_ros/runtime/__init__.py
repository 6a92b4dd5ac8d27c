"""
How the package's nodes run on rclpy: base classes, executors, readers off the executor.

The one layer that reaches into rclpy below its public API (the lean executor, the
service desk, inboxes, trusted subscriptions, the lifecycle service's guard), so that
a new rclpy release meets it here alone; ``executors`` falls back to rclpy's own
executor on an rclpy version it does not mirror. Nothing is re-exported here.
"""
