<?xml version="1.0" encoding="UTF-8"?>
<!--
  A Fast DDS profile for a subscriber of brain_motion_node on the same host: the receiver of
  bench/bench_realtime.py's subscriber-profile option (docs/realtime.md, round 9).

  Two waits of Fast DDS' shared memory last a third of a port's healthy_check_timeout_ms
  (default 1000 ms: 333 ms), set by the process that created the port, here the subscriber:
  its listener's wait for the port's next message, which a missed wake-up turns into a full
  timeout (try_push notifies only when the ring buffer looked empty before the push), and a
  writer's health check when it opens the port (eProsima/Fast-DDS#6535). The realtime
  benchmark's 333 ms stalls are one of them: with 60 ms here (a 20 ms wait) the benchmark
  had no 333 ms stall in 10 runs and one gap of 24 ms; the node's own setting did not change
  their length.

  The price: a writer's watchdog declares this port dead when a waiting listener has not
  checked in for healthy_check_timeout_ms, or has been processing one message that long, so a
  subscriber that is descheduled or stopped for longer than 60 ms can lose its port (and
  samples until it is made again). Not the node's default for that reason; a measurement
  aid, and an option for a subscriber that needs its p99 more than that robustness.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>subscriber_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>subscriber_shm</transport_id>
      <type>SHM</type>
      <healthy_check_timeout_ms>60</healthy_check_timeout_ms>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="subscriber_shm60" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>subscriber_udp</transport_id>
        <transport_id>subscriber_shm</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
