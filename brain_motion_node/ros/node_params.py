"""Parameters of the node shell itself (not of the per-sample pipeline); no rclpy here."""

from ..io.bags import IMU_TOPIC

NODE_PARAMS = {
    # name: (default, description)
    "imu_topics": ([IMU_TOPIC], "IMU input topics (sensor_msgs/Imu), one per sensor; "
                                "/<ns>/head/imu -> /<ns>/brain/state, /<ns>/brain/injury_risk."),
    "qos_depth": (4000, "Depth of the best-effort input queue; bursty sensors and a busy "
                        "host need it deep (docs/realtime.md: depth 5 lost 2% at 1 kHz here; "
                        "at 8 kHz beside a CPU hog 1000 shed 4-6%, 4000 0-3.3%)."),
    "output_depth": (1000, "Depth of the reliable output queues."),
    "diagnostics_period_s": (1.0, "Period of /diagnostics, s."),
    "no_data_warning_s": (5.0, "Warn once when no IMU sample arrived for this long, s."),
    "publish_state": (True, "Publish /brain/state for every processed sample."),
    "state_batch": (False, "Also publish /<ns>/brain/state_batch (BrainStateBatch): the "
                           "states of each burst of samples in one message."),
    "state_batch_depth": (100, "Depth of the reliable /brain/state_batch queue, in batches "
                               "(each up to 256 states): bounds the node's memory."),
    "state_batch_period_s": (0.0, "Hold the states of /brain/state_batch up to this long and "
                                  "publish them in one message (fewer publishes, less CPU, up "
                                  "to this much latency); 0: one batch per burst, s."),
    "receive_period_s": (0.0, "Wake for the input at most once per this period while samples "
                              "flow and take what arrived meanwhile together (less CPU per "
                              "sample, up to this much latency); 0: wake for every burst, s."),
    "state_decimation": (1, "Publish every Nth /brain/state (1: every sample)."),
    "overload_max_lag_s": (0.25, "Shed load when the node is busy and this far behind the stream (s)."),
    "state_file": ("", "Where the node keeps its impact state across restarts (JSON); empty: "
                       "$ROS_HOME/brain_motion/<node name>.state.json (ROS_HOME defaults to ~/.ros)."),
}
NODE_ONLY_PARAMS = frozenset(NODE_PARAMS)
