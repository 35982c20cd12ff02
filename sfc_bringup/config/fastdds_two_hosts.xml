<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile for the graph across two hosts (docs/deployment.md): both hosts load it with
    export FASTRTPS_DEFAULT_PROFILES_FILE=sfc_bringup/config/fastdds_two_hosts.xml   (Fast DDS 2.x, Jazzy)
    export FASTDDS_DEFAULT_PROFILES_FILE=...                                         (Fast DDS 3.x)
  sfc run --two-hosts sets both. It changes only the timing of the reliable protocol; the QoS of
  every topic stays the one the nodes ask for (sfc_ros.topics), which rmw_fastrtps sets on top.

  A reliable sample lost on the wire is resent when the reader NACKs it, and the reader NACKs when
  a HEARTBEAT from the writer tells it what it missed. Fast DDS's default heartbeat period is 3 s,
  so every lost sample of the few a control step needs (outlet and applied setpoint to the
  estimator, the setpoint back to the plant) costs up to 3 s: at 30 % loss most steps missed their
  lockstep timeout. Heartbeats go out only while a writer has unacknowledged samples, so a short
  period costs nothing on an idle link. Measured (docs/deployment.md, "Network faults").
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="sfc_two_hosts_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <!-- a silent participant is dropped after 30 s (default 20 s): a link down for 20 s
                 keeps every reader and writer matched, so what was sent meanwhile arrives when
                 the link is back; a side that died is seen gone 30 s after its last word -->
            <leaseDuration><sec>30</sec><nanosec>0</nanosec></leaseDuration>
            <leaseAnnouncement><sec>3</sec><nanosec>0</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="sfc_two_hosts_writer" is_default_profile="true">
      <times>
        <!-- the first heartbeat after a sample: at once -->
        <initialHeartbeatDelay><sec>0</sec><nanosec>0</nanosec></initialHeartbeatDelay>
        <!-- while samples are unacknowledged: every 5 ms (default 3 s) -->
        <heartbeatPeriod><sec>0</sec><nanosec>5000000</nanosec></heartbeatPeriod>
        <!-- answer a NACK at once (default 5 ms) -->
        <nackResponseDelay><sec>0</sec><nanosec>0</nanosec></nackResponseDelay>
      </times>
    </data_writer>
    <data_reader profile_name="sfc_two_hosts_reader" is_default_profile="true">
      <times>
        <!-- NACK what a heartbeat shows missing at once (default 5 ms) -->
        <heartbeatResponseDelay><sec>0</sec><nanosec>0</nanosec></heartbeatResponseDelay>
        <!-- the first ACKNACK after matching: at once (default 70 ms) -->
        <initialAcknackDelay><sec>0</sec><nanosec>0</nanosec></initialAcknackDelay>
      </times>
    </data_reader>
  </profiles>
</dds>
