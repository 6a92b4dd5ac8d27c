"""
The control logic of one tick: the control loop, Kalman filter, LQR feedback, lockstep.

Also the rule of which way a safety limit may move at run time (``limits``) and the
vehicle's own failsafe (``failsafe``).

Small classes over numpy that the nodes call; free of rclpy, so they are tested in
plain Python. Imports only ``core``.
"""

from .. import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    'control_loop': ('check_depth_timeout', 'ControlLoop', 'MODES'),
    'failsafe': ('Failsafe',),
    'limits': ('HIGHER', 'loosening', 'LOWER'),
    'lockstep': ('Lockstep',),
    'plan_schedule': ('PlanSchedule', 'remaining_peak', 'ScheduledPlan', 'stop_within'),
    'request_queue': ('DepthRequest', 'RequestQueue', 'StartupGrace'),
    'state_estimator': ('DepthKalmanFilter', 'FilterNoise'),
    'tracking_controller': ('feedback_law', 'lqr_gain', 'TrackingController'),
})
