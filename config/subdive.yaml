# Parameters of all subdive_ros nodes, under their node names:
#   ros2 run subdive_ros planner --ros-args --params-file config/subdive.yaml
# Floats are written as floats (10.0, not 10): a parameter keeps the type it was declared
# with, and an integer for a float parameter is refused.
/**:
  ros__parameters:
    # The plant drives /clock; every node runs on simulated time.
    use_sim_time: true

planner:
  ros__parameters:
    method: fitted                # fitted | search | min-time
    laws_file: ''                 # '' = the installed config/fitted_laws.yaml
    damping_per_s: 0.005          # a [1/s], read-only
    u_max: 2.5e-05                # |u| limit [m/s^3], read-only
    max_operating_depth_m: 1500.0 # deepest accepted initial_depth [m]
    start_delay_s: 0.5            # a plan starts this long after its request [s]

controller:
  ros__parameters:
    rate_hz: 10.0                 # command rate [Hz], read-only; = 1 / plant step_s
    damping_per_s: 0.005          # a [1/s], read-only
    u_max: 2.5e-05                # |u| limit [m/s^3]; plans beyond it refused, commands clamped

plant:
  ros__parameters:
    initial_depth_m: 100.0        # start at rest here [m], read-only
    damping_per_s: 0.005          # a [1/s], read-only
    step_s: 0.1                   # integration and clock step [s], read-only
    publish_period_s: 0.1         # depth/state period, whole steps [s]
    drive_clock: true             # publish /clock, read-only
    real_time_factor: 20.0        # simulated s per wall s; 0 = as fast as the handshake allows
    command_timeout_s: 1.0        # simulated s without u_ref before the safe u = 0 [s]
    command_wait_s: 0.5           # wall s to wait for the controller's answer per tick

recorder:
  ros__parameters:
    topics: ['depth', 'state', 'u_ref', 'reference', 'plan', '/diagnostics']
    bag_path: ''                  # '' = the recorder's default
    storage: mcap
