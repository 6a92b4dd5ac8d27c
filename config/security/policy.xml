<?xml version="1.0" encoding="UTF-8"?>
<!--
  SROS2 access-control policy of subdive_ros (sros2 policy format 0.2.0): one enclave per
  node process, one profile per node, granting exactly the endpoints the node creates
  (test/test_security.py checks it against the running nodes). Relative names resolve in
  the profile's ns, "~/" names under the node. For a namespaced vehicle (__ns:=/sub1) set
  ns="/sub1" in every profile; add a trusted_operator node's own enclave to let it publish
  initial_depth / target_depth; with depth_source pressure or odometry, grant that topic to
  controller and planner_state_reader instead of depth and state. Usage: README, "Security".
-->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/subdive_ros/planner">
      <profiles>
        <!-- Plans on request (restricted further with trusted_operator). -->
        <profile ns="/" node="planner">
          <topics publish="ALLOW">
            <topic>plan</topic>
            <topic>~/transition_event</topic>
            <topic>/diagnostics</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>initial_depth</topic>
            <topic>target_depth</topic>
            <topic>plan</topic>
            <topic>plan_in_force</topic>
            <topic>/clock</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/hold</service>
            <service>~/surface</service>
            <service>~/change_state</service>
            <service>~/get_state</service>
            <service>~/get_available_states</service>
            <service>~/get_available_transitions</service>
            <service>~/get_transition_graph</service>
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
        <!-- The planner's companion node (same process and enclave): reads the state. -->
        <profile ns="/" node="planner_state_reader">
          <topics publish="ALLOW">
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>state</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/get_type_description</service>
          </services>
        </profile>
        <!-- The planner's companion node (same process and enclave): reads /clock after
             planning, while the planner's executor is busy. -->
        <profile ns="/" node="planner_clock_reader">
          <topics publish="ALLOW">
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/subdive_ros/controller">
      <profiles>
        <!-- Flies trusted_planner's plans; the only node granted u_ref. -->
        <profile ns="/" node="controller">
          <topics publish="ALLOW">
            <topic>u_ref</topic>
            <topic>reference</topic>
            <topic>setpoint_pose</topic>
            <topic>setpoint_twist</topic>
            <topic>setpoint_accel</topic>
            <topic>plan_in_force</topic>
            <topic>~/transition_event</topic>
            <topic>/diagnostics</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>plan</topic>
            <topic>depth</topic>
            <topic>/clock</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/zero_depth</service>
            <service>~/change_state</service>
            <service>~/get_state</service>
            <service>~/get_available_states</service>
            <service>~/get_available_transitions</service>
            <service>~/get_transition_graph</service>
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/subdive_ros/plant">
      <profiles>
        <!-- The simulated vehicle and time source (on a vehicle: its drivers). -->
        <profile ns="/" node="plant">
          <topics publish="ALLOW">
            <topic>depth</topic>
            <topic>pressure</topic>
            <topic>odometry</topic>
            <topic>state</topic>
            <topic>/clock</topic>
            <topic>/diagnostics</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>u_ref</topic>
            <topic>reference</topic>
            <topic>initial_depth</topic>
            <topic>plan</topic>
            <topic>/recorder_progress</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/subdive_ros/recorder">
      <profiles>
        <!-- Records its default topics (other topics need adding here). -->
        <profile ns="/" node="recorder">
          <topics publish="ALLOW">
            <topic>/recorder_progress</topic>
            <topic>/diagnostics</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>depth</topic>
            <topic>state</topic>
            <topic>u_ref</topic>
            <topic>reference</topic>
            <topic>plan</topic>
            <topic>plan_in_force</topic>
            <topic>/diagnostics</topic>
            <topic>/clock</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
