"""
The control logic of one tick: the control loop, Kalman filter, LQR feedback, lockstep.

Also the rule of which way a safety limit may move at run time (``limits``).

Small classes over numpy that the nodes call; free of rclpy, so they are tested in
plain Python. Imports only ``core``.
"""

from .control_loop import check_depth_timeout, ControlLoop, MODES, ScheduledPlan
from .limits import HIGHER, loosening, LOWER
from .lockstep import Lockstep
from .request_queue import DepthRequest, RequestQueue, StartupGrace
from .state_estimator import DepthKalmanFilter, FilterNoise
from .tracking_controller import feedback_law, lqr_gain, TrackingController

__all__ = [
    'ControlLoop', 'DepthKalmanFilter', 'DepthRequest', 'FilterNoise', 'HIGHER', 'LOWER',
    'Lockstep', 'MODES', 'RequestQueue', 'ScheduledPlan', 'StartupGrace', 'TrackingController',
    'check_depth_timeout', 'feedback_law', 'loosening', 'lqr_gain']
