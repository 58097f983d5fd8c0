<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS: UDPv4 only (no shared-memory transport), for a graph split across hosts or network
     namespaces: export FASTRTPS_DEFAULT_PROFILES_FILE=config/fastdds_udp_only.xml (Fast DDS 2.x, as in
     Jazzy; FASTDDS_DEFAULT_PROFILES_FILE for Fast DDS 3). See docs/deployment.md. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_only</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="ftc_ros_udp_only" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>udp_only</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
