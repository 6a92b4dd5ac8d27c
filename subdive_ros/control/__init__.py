"""
The control logic of one tick: the control loop, Kalman filter, LQR feedback, lockstep.

Small classes over numpy that the nodes call; free of rclpy, so they are tested in
plain Python. Imports only ``core``.
"""

from .control_loop import check_depth_timeout, ControlLoop, MODES, ScheduledPlan
from .lockstep import Lockstep
from .request_queue import DepthRequest, RequestQueue, StartupGrace
from .state_estimator import DepthKalmanFilter, FilterNoise
from .tracking_controller import feedback_law, lqr_gain, TrackingController

__all__ = [
    'ControlLoop', 'DepthKalmanFilter', 'DepthRequest', 'FilterNoise', 'Lockstep', 'MODES',
    'RequestQueue', 'ScheduledPlan', 'StartupGrace', 'TrackingController',
    'check_depth_timeout', 'feedback_law', 'lqr_gain']
