<?xml version="1.0" encoding="UTF-8" ?>
<!-- flm processes on one machine: UDPv4 on the loopback only, no shared-memory transport.
     The reach of ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (what rmw_fastrtps builds for it:
     metatraffic unicast only, 127.0.0.1 as initial peer, 32 participants probed) without the
     shared-memory ports a killed process can leave wedged. See flm_ros_common.transport. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>flm_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="flm_udp_loopback" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>flm_udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <!-- Fast DDS's default announcements left a newcomer unknown to a running participant
               until a later periodic announcement (3 s apart) in 5 of 8 starts of a 1-topic probe
               and in most rig starts (2026-12-23): 20 initial ones, 100 ms apart, then one a
               second. See flm_ros_common.transport. -->
          <discovery_config>
            <initialAnnouncements>
              <count>20</count>
              <period><sec>0</sec><nanosec>100000000</nanosec></period>
            </initialAnnouncements>
            <leaseAnnouncement><sec>1</sec><nanosec>0</nanosec></leaseAnnouncement>
          </discovery_config>
          <!-- a unicast entry keeps Fast DDS from adding its default multicast locator -->
          <metatrafficUnicastLocatorList>
            <locator/>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
