<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile of the launch-free mission runner (`subdive mission`) and
  of the nodes it starts; it is theirs only when FASTRTPS_DEFAULT_PROFILES_FILE /
  FASTDDS_DEFAULT_PROFILES_FILE are unset (yours wins otherwise).

  Only discovery timing changes: each participant re-announces itself every 0.25 s
  instead of every 3 s. Participant announcements are best effort; when four processes
  start at once on two cores, one of them regularly missed the initial exchange and was
  discovered only at the next announcement, 3 s later. Transports, peers and the
  discovery range (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) are ROS's, untouched.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="subdive_mission" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>250000000</nanosec>
          </leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
