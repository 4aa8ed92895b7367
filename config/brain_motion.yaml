# brain_motion_node parameters (ROS 2 params file). Generated from the code's
# defaults by `python -m brain_motion_node.ros.param_docs`; all SI units.
# Use: brain_motion_node --ros-args --params-file config/brain_motion.yaml
#      brain-motion evaluate BAGS -o OUT --params config/brain_motion.yaml
brain_motion:
  ros__parameters:
    # IMU input topics (sensor_msgs/Imu), one per sensor: one node serves a team. For
    # /<ns>/head/imu the node publishes /<ns>/brain/state, /<ns>/brain/state_batch and
    # /<ns>/brain/injury_risk (another name /<ns>/<x>: the same under /<ns>), with its
    # own pipeline, impact numbering, state file and /diagnostics statuses
    # ('brain_motion /<ns>: input'). The default /head/imu keeps /brain/state.
    # launch/team.launch.py makes the list from a YAML list of athletes. The old single-
    # sensor name imu_topic: X is still read, as imu_topics: [X] (giving both is an
    # error).
    imu_topics: [/head/imu]
    # Depth of the best-effort input queue. Mouthguards flush a FIFO every few ms; a
    # depth of 5 (qos_profile_sensor_data) lost 2% at 1 kHz on this kind of machine. The
    # node sheds load only when it is more than half the queue (and overload_max_lag_s)
    # behind, so the depth also sets how long a stall it rides out: 4000 holds 0.5 s at
    # 8 kHz, a stall of up to 0.25 s is caught up without shedding (8 kHz beside a CPU
    # hog: 1000 shed 4-6% in 3 of 3 runs, 4000 nothing in 3 of 6 and at most 3.3%;
    # docs/realtime.md).
    qos_depth: 4000
    # Depth of the reliable /brain/state and /brain/injury_risk queues.
    output_depth: 1000
    # Period of /diagnostics (s): rates, samples in / processed / rejected by reason,
    # saturation, impacts.
    diagnostics_period_s: 1.0
    # Warn once if no IMU sample arrived this long after start (s).
    no_data_warning_s: 5.0
    # Publish /brain/state for every processed sample (false: risk, and the batch topic
    # if state_batch is true).
    publish_state: true
    # Also publish /<ns>/brain/state_batch (brain_motion_msgs/BrainStateBatch): the
    # states of one burst of IMU samples (what was queued when the node took the first
    # of them, at most 256) in one message, each element the bytes of the per-sample
    # BrainState. Every processed sample's state is in it (state_decimation does not
    # apply); with publish_state false it replaces the per-sample topic at a fraction of
    # the cost (docs/realtime.md).
    state_batch: false
    # Depth of the reliable /<ns>/brain/state_batch queue, in messages. A batch holds
    # the states of one burst: about 4 at 4 kHz, 1 for a 1 kHz sensor, but up to 256
    # (some 38 KB: 150 B a state) when the node catches up after a stall, and the writer
    # keeps its last state_batch_depth batches per sensor: at most about depth x 38 KB
    # of memory per sensor. With 1000 (output_depth) a team of 16 on a loaded host grew
    # to 203 MB in 4 min and was still growing; with 20 it levelled off at 157 MB
    # (docs/realtime.md). 100 batches are 0.1 s of a 1 kHz burst stream that a
    # subscriber may fall behind before it loses batches.
    state_batch_depth: 100
    # Hold the states of /<ns>/brain/state_batch for up to this long (s) and publish
    # them in one message. A publish costs the node about the same CPU whatever the
    # number of states in it (most of it waking the reader's thread: docs/realtime.md,
    # rounds 6-7), so fewer, larger batches cut the node's CPU per sample; every state
    # is still published, at most this much later (a risk message first sends the states
    # before it). 0: one batch per burst of samples, the lowest latency. Applies in the
    # node's own receive loop (brain_motion_node); under another executor each burst is
    # published at once (docs/realtime.md).
    state_batch_period_s: 0.0
    # Wake for the IMU input at most once per this period (s) while samples flow: after
    # a wake-up that took samples the node sleeps out the rest of the period, then takes
    # everything that arrived meanwhile as one burst (one pass of the compiled pipeline,
    # one state batch). Each wake-up and each publish costs tens of microseconds here
    # whatever it carries, so at 4 kHz 0.001 cuts the node's CPU per sample by 15-20 %
    # (about 1.4-1.5x a do-nothing subscriber, quiet medians; with state_batch_period_s
    # 0.005 and this 0.002, about 1x); every sample is still processed, up to this much
    # later (docs/realtime.md). A stream that pauses is served at its next sample. 0:
    # wake for every burst, the lowest latency. Applies in the node's own receive loop
    # (brain_motion_node).
    receive_period_s: 0.0
    # Publish every Nth /brain/state (1: every sample). The model, the metrics and the
    # flag still run on every sample; at 8 kHz input, 2 halves the output cost that
    # dominates the node's time (docs/realtime.md).
    state_decimation: 1
    # Overload guard: when the node is saturated (callbacks back to back) and more than
    # this (s) behind the sensor's timeline, incoming samples are dropped, counted as
    # rejected.overload, until the lag is half of it; a burst far above the sustainable
    # rate then costs samples, not an ever-growing delay.
    overload_max_lag_s: 0.25
    # Impact state kept across restarts (JSON, written at each risk update): a node
    # killed during an impact closes it as incomplete when it starts again, and impact
    # ids go on. Empty: $ROS_HOME/brain_motion/<node name>.state.json.
    state_file: ''
    # Brain model parameter set: a bundled name (default, subject1, subject2, subject3,
    # pmhs) or the path of a YAML file (as written by brain-motion fit). docs/model.md
    # lists the sets and their sources.
    model_params: default
    # nonlinear: the constrained 1-DOF model (Laksari 2015, the product's baseline);
    # linear: its linearization (A.10), exactly discretized.
    model: nonlinear
    # If not empty, IMU samples whose header.frame_id differs are rejected (reason
    # wrong_frame). Empty: any frame is accepted.
    sensor_frame_id: ''
    # header.frame_id of the published states (the head frame, REP-103).
    output_frame_id: head
    # Period of /brain/injury_risk during an impact (s); one is also sent at impact
    # start, when the flag rises, and at impact end (impact_complete).
    risk_period_s: 0.01
    # The flag: at_risk when the combined rotation of the three planes, sqrt(sum_i (w_i
    # peak |theta_i|)^2), of an impact exceeds this (rad, sagittal equivalent).
    # Calibrated in docs/risk.md.
    theta_threshold_rad: 0.3336
    # A stamp at least this far (s) behind the last one, confirmed by the next sample,
    # is taken as a sensor clock reset: the impact ends and a new timeline starts.
    # Shorter steps back are rejected as out_of_order.
    clock_reset_s: 1.0
    estimator:
      # Gyro white-noise standard deviation (rad/s) used when the message has no
      # angular_velocity_covariance.
      gyro_noise_rad_s: 0.17
      # Kalman process noise: spectral density of the white angular jerk (rad^2/s^5),
      # tuned on measured headform impacts (docs/estimation.md).
      jerk_psd_rad2_s5: 31600000.0
      # Process noise of the offline RTS smoother (rad^2/s^5), used by fit / diagnose.
      smoother_jerk_psd_rad2_s5: 100000000.0
      # Prior standard deviation of angular acceleration at start and after a filter
      # restart (rad/s^2).
      initial_alpha_std_rad_s2: 1000.0
      # Declared gyro full scale (rad/s); 0 (default) = not declared: no gyro value is
      # treated as clipped. Set it to the sensor's range (e.g. 34.907 for 2000 deg/s) to
      # have clipped lobes reconstructed (docs/estimation.md).
      gyro_full_scale_rad_s: 0.0
      # Fraction above the declared gyro full scale still read as at full scale; larger
      # values are counted as above_full_scale and used as data.
      gyro_full_scale_tolerance: 0.01
      # Accelerometer full scale (m/s^2); default 200 g.
      accel_full_scale_m_s2: 1961.33
      # A channel at or beyond this fraction of full scale is saturated: counted; a gyro
      # channel is used as a measurement and its clipped lobe reconstructed, an
      # accelerometer channel is held at full scale.
      saturation_fraction: 0.98
      # Row-major 3x3 rotation R with v_head = R v_sensor (head frame: x anterior, y
      # left, z up).
      sensor_to_head_rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
      # Position of the sensor relative to the head CG, head frame (m); tangential and
      # centripetal terms are compensated with it.
      lever_arm_m: [0.0, 0.0, 0.0]
      # Length of the quiet pre-impact window whose mean specific force is taken as
      # gravity + bias (s).
      baseline_duration_s: 0.02
      # The baseline window is accepted only if |omega| stays below this (rad/s).
      baseline_quiet_gyro_rad_s: 1.0
      # ... and the specific force's standard deviation stays below this (m/s^2).
      baseline_quiet_accel_std_m_s2: 2.0
      # Remove the mean gyro over the baseline as bias.
      gyro_bias_from_baseline: false
      # A stamp step longer than this restarts the filter (s).
      max_gap_s: 0.1
      # Lower bound of the filter variances.
      variance_floor: 1.0e-12
      # Number of distinct sample intervals whose discretization is cached.
      dt_cache_size: 256
    segmenter:
      # Impact trigger on |linear acceleration| at the CG, gravity removed (m/s^2);
      # default 10 g as mouthguards use.
      lin_threshold_m_s2: 98.06649999999999
      # Impact trigger on |angular acceleration| (rad/s^2).
      ang_threshold_rad_s2: 1000.0
      # Samples this long before the trigger belong to the impact (s).
      pre_trigger_s: 0.02
      # The impact ends after this long below both thresholds (s).
      quiet_time_s: 0.1
      # A stamp gap at least this long ends the impact and restarts the filters (s); the
      # bag contract separates impacts by 0.5 s.
      gap_s: 0.5
      # Longest impact (s): guards against a stuck trigger.
      max_duration_s: 2.0
