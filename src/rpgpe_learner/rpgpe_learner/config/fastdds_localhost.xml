<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile of simulated runs (bringup sets FASTRTPS_DEFAULT_PROFILES_FILE to it):
     every participant uses only UDP on the loopback interface and shared memory, so nothing
     outside this host (or its network namespace) can discover or reach the nodes, not even
     a peer that names this host as a static peer. ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
     alone limits discovery, not who may connect. Measured: tests/test_isolation.py. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>rpgpe_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>rpgpe_shm</transport_id>
      <type>SHM</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="rpgpe_localhost" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>rpgpe_udp_loopback</transport_id>
        <transport_id>rpgpe_shm</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
