<?xml version="1.0" encoding="UTF-8" ?>
<!-- The Fast DDS profile every msbs process loads unless FASTRTPS_DEFAULT_PROFILES_FILE
     names another (msbs_graph/middleware.py says why, BENCHMARKS.md "Start-up and
     shutdown" what it saves). Only two timings differ from Fast DDS 2.14's defaults;
     rmw_fastrtps still sets the ROS QoS, the transports and the discovery range. The
     loop's processes load a copy with UDP on the loopback only, no shared memory
     (middleware.without_shared_memory). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="msbs_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <!-- Announce the participant every 0.5 s, not 3 s: one that started before
               the others and missed their first announcements is found within 0.5 s. -->
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>500000000</nanosec>
          </leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="msbs_writer" is_default_profile="true">
    <times>
      <!-- Heartbeat every 0.1 s, not 3 s: a reliable reader acknowledges (and asks again
           for what it lost) on the writer's heartbeat. -->
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
