<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of brain_motion_node. With Fast DDS' default participant lease (20 s), a
  node that was killed stays "alive" in its peers' discovery for up to 20 s; a node started
  again on the same host reuses the same ports, and publishers keep sending the IMU stream
  to the dead reader's entry: the restarted node receives nothing until the lease ends
  (measured here: 15.5 s; tests/test_restart.py). A 2 s lease announced every 0.5 s makes
  peers forget a dead node within about 2 s.
  The UDP receive buffer of the data sockets is 4 MiB (the OS default, 208 KiB, holds about
  90 IMU datagrams, some 45 ms at 2 kHz): a node descheduled longer than that on a busy host
  lost best-effort samples from a sensor on another machine in the kernel (Udp RcvbufErrors;
  measured 23 and 87 of 12000 over a veth link, tests/test_two_hosts.py). It takes an
  explicit UDPv4 transport (the participant-level listenSocketBufferSize was not applied by
  this Fast DDS: `ss -uampn` showed rb212992), with shared memory kept for local peers.
  Linux caps it at net.core.rmem_max (raise that on the node's machine if it is lower:
  sysctl -w net.core.rmem_max=4194304).
  Shared memory (local peers, such as a sensor driver on the same computer): every sample
  sent to the node is a descriptor in the node's SHM port queue until the node's DDS
  thread takes it. Fast DDS's default of 512 descriptors (128 ms at 4 kHz, 32 ms for a team
  of 16 sensors at 1 kHz) overflowed whenever the node was descheduled longer: the node
  stopped (SIGSTOP) for 0.3 s in a 2 kHz stream lost 88-92 samples (= 600 - 512), for
  1.0 s 1488-1496 (= 2000 - 512), bench/bench_dds_loss.py, docs/realtime.md. Here: 16384.
  The second limit is the sender's: its SHM segment (default 512 KiB, about 512 IMU
  samples) recycles buffers the node has not read yet, so a longer stall still loses the
  excess unless the sensor driver's own profile raises segment_size (16 MiB: no loss for
  stops of 0.3 and 1.0 s). The node's own segment (4 MiB) does the same for its outputs
  towards a subscriber that stalls.
  Its writers (state_batch, state, injury_risk, diagnostics: all reliable) announce a
  heartbeat every 20 ms instead of Fast DDS' 3 s. A reliable reader asks for a lost sample
  only after a heartbeat, and delivers in order: with 3 s, one batch lost on a network
  link would hold every later state for up to 3 s and then be gone (the KEEP_LAST history,
  state_batch_depth, holds 0.1 s at one batch per ms). That is the RTPS protocol, not a
  measurement: no loss on the writer's side was produced here. This period was first meant
  for the 50-335 ms delivery stalls of the realtime benchmark; they stayed with it, and the
  evidence points at the virtual machine (docs/realtime.md, round 6). Cost: the node's
  event thread used 21 instead of 17 clock ticks over one 10 s stream at 4 kHz (one reader).
  The same writers keep a sample's NACK suppression for 10 ms instead of Fast DDS' 0. The
  suppression timer is restarted by every reliable write once it has run out, and a restart
  wakes the participant's event thread: with 0 that was one wake-up of a sleeping thread
  per publish (py-spy: 18 % of the node's main thread in ResourceEvent::notify), and on
  this virtual machine waking a sleeping thread is what a publish costs. With 10 ms a
  publish finds the timer running and wakes nobody but the reader. Measured in three
  interleaved pairs at 4 kHz, one batch per burst: the event thread's CPU fell from
  7.5-13.2 to 1.2-1.5 us per sample in every pair; the node's total fell in two of the
  three, within a run-to-run spread as large as the saving (bench/bench_realtime.py,
  docs/realtime.md round 7). What it changes in the
  protocol: a NACK for a sample sent less than 10 ms ago is ignored (the sample is taken to
  be in flight); it is repaired at the next heartbeat's NACK instead, 20-30 ms after it was
  first sent.
  The node uses this file unless FASTRTPS_DEFAULT_PROFILES_FILE is already set
  (parameter-free: it must be known before the DDS participant exists).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>brain_motion_udp</transport_id>
      <type>UDPv4</type>
      <receiveBufferSize>4194304</receiveBufferSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>brain_motion_shm</transport_id>
      <type>SHM</type>
      <port_queue_capacity>16384</port_queue_capacity>
      <segment_size>4194304</segment_size>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="brain_motion_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>brain_motion_udp</transport_id>
        <transport_id>brain_motion_shm</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <discovery_config>
          <leaseDuration>
            <sec>2</sec>
            <nanosec>0</nanosec>
          </leaseDuration>
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>500000000</nanosec>
          </leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="brain_motion_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>20000000</nanosec>
      </heartbeatPeriod>
      <nackSupressionDuration>
        <sec>0</sec>
        <nanosec>10000000</nanosec>
      </nackSupressionDuration>
    </times>
  </data_writer>
</profiles>
