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
    autostart: true               # read-only: configure and activate at start (false: lifecycle)
    method: fitted                # fitted | search | min-time
    laws_file: ''                 # '' = the installed config/fitted_laws.yaml
    damping_per_s: 0.005          # a [1/s], read-only
    u_max: 2.5e-05                # |u| limit [m/s^3], read-only
    max_operating_depth_m: 1500.0 # deepest accepted initial_depth [m]
    start_delay_s: 0.5            # a plan starts this long after its request [s]
    margin: 0.0                   # share of u_max plans leave to feedback (0.55 in feedback mode)
    request_period_s: 0.05        # at most one request planned per period [s, steady clock]
    max_state_age_s: 5.0          # a target_depth needs a vehicle state at most this old [s]
    startup_grace_s: 1.0          # wall s, read-only: at start, no plan and no report until the
                                  # plan in force is learnt (plan, plan_in_force) or this passed
    trusted_operator: ''          # read-only: node whose initial_depth/target_depth are taken;
                                  # '' = from any node (README, Security)
    depth_source: depth           # read-only: the vehicle state a target_depth plans from:
                                  # depth (the state topic) | pressure | odometry (at rest)
    surface_pressure_pa: 101325.0 # read-only: absolute pressure at depth 0 [Pa]
    water_density_kg_m3: 1025.0   # read-only: rho [kg/m^3] (fresh water 1000)
    gravity_mps2: 9.80665         # read-only: g [m/s^2]
    odometry_frame_convention: enu  # read-only: enu (z up: depth = -z) | ned (z down)

controller:
  ros__parameters:
    autostart: true               # read-only: configure and activate at start (false: lifecycle)
    rate_hz: 10.0                 # command rate [Hz], read-only; = 1 / plant step_s
    damping_per_s: 0.005          # a [1/s], read-only
    u_max: 2.5e-05                # |u| limit [m/s^3]; plans beyond it refused, commands clamped
    mode: feedforward             # feedforward (the paper's open loop) | feedback (Kalman + LQR);
                                  # feedback needs plans with the planner's margin (e.g. 0.55)
    depth_timeout_s: 1.0          # simulated s without a depth reading before it is stale
                                  # (reported; feedback mode then flies the feedforward)
    depth_timeout_wall_s: 2.0     # wall s (steady clock) without a depth reading before it is
                                  # stale too: reports a dead plant, whose clock has stopped
    depth_period_s: 0.1           # read-only: the depth sensor's period [s] (the plant's
                                  # publish_period_s); on simulated time a feedback tick at a
                                  # multiple of it waits for its reading (0: none waits)
    depth_wait_s: 0.25            # read-only: wall s such a tick waits (< command_wait_s)
    filter_gauge_noise_std_m: 0.05  # gauge noise the feedback filter assumes [m], read-only
    trusted_planner: planner      # read-only: plans from any other node are refused
    depth_source: depth           # read-only: depth (std_msgs/Float64) | pressure
                                  # (sensor_msgs/FluidPressure) | odometry (nav_msgs/Odometry)
    surface_pressure_pa: 101325.0 # read-only: absolute pressure at depth 0 [Pa] (~/zero_depth)
    water_density_kg_m3: 1025.0   # read-only: rho [kg/m^3] (fresh water 1000)
    gravity_mps2: 9.80665         # read-only: g [m/s^2]
    odometry_frame_convention: enu  # read-only: enu (z up: depth = -z) | ned (z down)
    setpoint_frame: map           # read-only: frame_id of setpoint_pose/_twist/_accel (ENU)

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
    # Water, read-only, all off by default (the paper's ideal plant):
    gauge_noise_std_m: 0.0        # depth-gauge noise, std per reading [m] (state stays true)
    constant_disturbance_mps3: 0.0  # buoyancy error added to u [m/s^3]
    slow_disturbance_std_mps3: 0.0  # slowly varying disturbance, stationary std [m/s^3]
    slow_disturbance_time_constant_s: 300.0  # its correlation time [s]
    plant_damping_per_s: 0.005    # the true plant's a [1/s]; = damping_per_s: no mismatch
    seed: 0                       # seed of the noise and the slow disturbance
    # The pressure it publishes: surface_pressure_pa + water_density_kg_m3 * gravity_mps2 * depth
    surface_pressure_pa: 101325.0 # read-only: absolute pressure at depth 0 [Pa]
    water_density_kg_m3: 1025.0   # read-only: rho [kg/m^3]
    gravity_mps2: 9.80665         # read-only: g [m/s^2]

recorder:
  ros__parameters:
    topics: ['depth', 'state', 'u_ref', 'reference', 'plan', 'plan_in_force', '/diagnostics']
    # bag_path is left to -p bag_path:=DIR (an entry here would win over -p);
    # without it the bag is subdive_<YYYYmmdd_HHMMSS> in the working directory.
    storage: mcap
    # A chunk is written and fsynced at least this often and at this size: a crash loses
    # at most the last period (subdive bag reindex restores the rest).
    flush_period_s: 1.0
    chunk_size_bytes: 1048576
    # Split the bag into files (0 = off), as rosbag2 does.
    max_bag_size_bytes: 0
    max_bag_duration_s: 0.0
