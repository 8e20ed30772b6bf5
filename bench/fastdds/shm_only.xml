<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS 2.14: shared memory as the only transport (discovery too), for
     bench/bench_cpu_per_cycle.py. rmw_fastrtps replaces the transports with its own
     (SHM + UDPv4) under ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, so use it with
     ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_only</transport_id>
      <type>SHM</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="shm_only" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm_only</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
