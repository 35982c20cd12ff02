<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of the nodes that are restarted when they die (on one host:
  sfc_contract.graph.RESTART_POLICIES). sfc run and the launch file set
    FASTRTPS_DEFAULT_PROFILES_FILE / FASTDDS_DEFAULT_PROFILES_FILE
  to this file for those nodes only.

  A process killed outright (SIGKILL, the OOM killer) says no goodbye: the other participants keep
  its readers and writers until its lease runs out, 20 s by Fast DDS's default. A controller
  restarted within that time would appear beside its own ghost, and two publishers under the
  controller's name on /sfc/setpoint is an authority alarm of the plant (docs/authority.md). With
  a lease of 4 s the ghost is gone 4 s after the kill; the restart policy waits 5 s
  (RestartPolicy.delay_s), so the new process never meets it. The lease is announced every 1 s:
  four announcements in a row must be lost before a live node is taken for dead.

  Their writers send a heartbeat every 0.1 s (Fast DDS: 3 s), so a reader acknowledges what it has
  within a tenth of a second: the plant waits at its end until its outlet's readers have every
  sample (exit_wait_for_readers_s; a restarted recorder takes what it missed from the plant's
  history), and with the default that wait took up to 3 s at every run's end.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="sfc_restartable_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>4</sec><nanosec>0</nanosec></leaseDuration>
            <leaseAnnouncement><sec>1</sec><nanosec>0</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="sfc_restartable_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
