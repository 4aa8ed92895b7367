"""One paragraph per parameter (meaning, units): the source of config/brain_motion.yaml.

``.venv/bin/python -m brain_motion_node.ros.param_docs > config/brain_motion.yaml`` regenerates the
shipped file from the code's defaults; tests/test_package.py checks that it is current.
"""

from __future__ import annotations

import sys

DOCS = {
    "imu_topics": "IMU input topics (sensor_msgs/Imu), one per sensor: one node serves a team. "
                  "For /<ns>/head/imu the node publishes /<ns>/brain/state, "
                  "/<ns>/brain/state_batch and /<ns>/brain/injury_risk (another name "
                  "/<ns>/<x>: the same under /<ns>), with its own pipeline, impact numbering, "
                  "state file and /diagnostics statuses ('brain_motion /<ns>: input'). The "
                  "default /head/imu keeps /brain/state. launch/team.launch.py makes the list "
                  "from a YAML list of athletes. The old single-sensor name imu_topic: X is "
                  "still read, as imu_topics: [X] (giving both is an error).",
    "qos_depth": "Depth of the best-effort input queue. Mouthguards flush a FIFO every few ms; a "
                 "depth of 5 (qos_profile_sensor_data) lost 2% at 1 kHz on this kind of machine. "
                 "The node sheds load only when it is more than half the queue (and "
                 "overload_max_lag_s) behind, so the depth also sets how long a stall it rides "
                 "out: 4000 holds 0.5 s at 8 kHz, a stall of up to 0.25 s is caught up without shedding (8 kHz "
                 "beside a CPU hog: 1000 shed 4-6% in 3 of 3 runs, 4000 nothing in 3 of 6 "
                 "and at most 3.3%; docs/realtime.md).",
    "output_depth": "Depth of the reliable /brain/state and /brain/injury_risk queues.",
    "diagnostics_period_s": "Period of /diagnostics (s): rates, samples in / processed / "
                            "rejected by reason, saturation, impacts.",
    "no_data_warning_s": "Warn once if no IMU sample arrived this long after start (s).",
    "publish_state": "Publish /brain/state for every processed sample (false: risk, and the "
                     "batch topic if state_batch is true).",
    "state_batch": "Also publish /<ns>/brain/state_batch (brain_motion_msgs/BrainStateBatch): the "
                   "states of one burst of IMU samples (what was queued when the node took "
                   "the first of them, at most 256) in one message, each element the bytes "
                   "of the per-sample BrainState. Every processed sample's state is in it "
                   "(state_decimation does not apply); with publish_state false it replaces "
                   "the per-sample topic at a fraction of the cost (docs/realtime.md).",
    "state_batch_depth": "Depth of the reliable /<ns>/brain/state_batch queue, in messages. A "
                         "batch holds the states of one burst: about 4 at 4 kHz, 1 for a 1 kHz "
                         "sensor, but up to 256 (some 38 KB: 150 B a state) when the node catches up after a "
                         "stall, and the writer keeps its last state_batch_depth batches per "
                         "sensor: at most about depth x 38 KB of memory per sensor. With 1000 "
                         "(output_depth) a team of 16 on a loaded host grew to 203 MB in 4 min "
                         "and was still growing; with 20 it levelled off at 157 MB "
                         "(docs/realtime.md). 100 batches are 0.1 s of a 1 kHz burst stream "
                         "that a subscriber may fall behind before it loses batches.",
    "state_batch_period_s": "Hold the states of /<ns>/brain/state_batch for up to this long (s) "
                            "and publish them in one message. A publish costs the node about "
                            "the same CPU whatever the number of states in it (most of it waking "
                            "the reader's thread: docs/realtime.md, rounds 6-7), so "
                            "fewer, larger batches cut the node's CPU per sample; every state "
                            "is still published, at most this much later (a risk message "
                            "first sends the states before it). 0: one batch per burst of "
                            "samples, the lowest latency. Applies in the node's own receive "
                            "loop (brain_motion_node); under another executor each burst is "
                            "published at once (docs/realtime.md).",
    "receive_period_s": "Wake for the IMU input at most once per this period (s) while samples "
                        "flow: after a wake-up that took samples the node sleeps out the rest "
                        "of the period, then takes everything that arrived meanwhile as one "
                        "burst (one pass of the compiled pipeline, one state batch). Each "
                        "wake-up and each publish costs tens of microseconds here whatever it "
                        "carries, so at 4 kHz 0.001 cuts the node's CPU per sample by 15-20 % "
                        "(about 1.4-1.5x a do-nothing subscriber, quiet medians; with "
                        "state_batch_period_s 0.005 and this 0.002, about 1x); every sample "
                        "is still processed, up to this "
                        "much later (docs/realtime.md). A stream that pauses is served at its "
                        "next sample. 0: wake for every burst, the lowest latency. Applies in "
                        "the node's own receive loop (brain_motion_node).",
    "state_decimation": "Publish every Nth /brain/state (1: every sample). The model, the metrics "
                        "and the flag still run on every sample; at 8 kHz input, 2 halves the "
                        "output cost that dominates the node's time (docs/realtime.md).",
    "overload_max_lag_s": "Overload guard: when the node is saturated (callbacks back to back) and "
                          "more than this (s) behind the sensor's timeline, incoming samples are "
                          "dropped, counted as rejected.overload, until the lag is half of it; a "
                          "burst far above the sustainable rate then costs samples, not an "
                          "ever-growing delay.",
    "state_file": "Impact state kept across restarts (JSON, written at each risk update): a node "
                  "killed during an impact closes it as incomplete when it starts again, and "
                  "impact ids go on. Empty: $ROS_HOME/brain_motion/<node name>.state.json.",
    "model_params": "Brain model parameter set: a bundled name (default, subject1, subject2, "
                    "subject3, pmhs) or the path of a YAML file (as written by brain-motion fit). "
                    "docs/model.md lists the sets and their sources.",
    "model": "nonlinear: the constrained 1-DOF model (Laksari 2015, the product's baseline); "
             "linear: its linearization (A.10), exactly discretized.",
    "sensor_frame_id": "If not empty, IMU samples whose header.frame_id differs are rejected "
                       "(reason wrong_frame). Empty: any frame is accepted.",
    "output_frame_id": "header.frame_id of the published states (the head frame, REP-103).",
    "risk_period_s": "Period of /brain/injury_risk during an impact (s); one is also sent at "
                     "impact start, when the flag rises, and at impact end (impact_complete).",
    "theta_threshold_rad": "The flag: at_risk when the combined rotation of the three planes, "
                           "sqrt(sum_i (w_i peak |theta_i|)^2), of an impact exceeds this "
                           "(rad, sagittal equivalent). Calibrated in docs/risk.md.",
    "clock_reset_s": "A stamp at least this far (s) behind the last one, confirmed by the next "
                     "sample, is taken as a sensor clock reset: the impact ends and a new "
                     "timeline starts. Shorter steps back are rejected as out_of_order.",
    "estimator.gyro_noise_rad_s": "Gyro white-noise standard deviation (rad/s) used when the "
                                  "message has no angular_velocity_covariance.",
    "estimator.jerk_psd_rad2_s5": "Kalman process noise: spectral density of the white angular "
                                  "jerk (rad^2/s^5), tuned on measured headform impacts "
                                  "(docs/estimation.md).",
    "estimator.smoother_jerk_psd_rad2_s5": "Process noise of the offline RTS smoother "
                                           "(rad^2/s^5), used by fit / diagnose.",
    "estimator.initial_alpha_std_rad_s2": "Prior standard deviation of angular acceleration at "
                                          "start and after a filter restart (rad/s^2).",
    "estimator.gyro_full_scale_rad_s": "Declared gyro full scale (rad/s); 0 (default) = not "
                                       "declared: no gyro value is treated as clipped. Set it "
                                       "to the sensor's range (e.g. 34.907 for 2000 deg/s) to "
                                       "have clipped lobes reconstructed (docs/estimation.md).",
    "estimator.gyro_full_scale_tolerance": "Fraction above the declared gyro full scale still "
                                           "read as at full scale; larger values are counted "
                                           "as above_full_scale and used as data.",
    "estimator.accel_full_scale_m_s2": "Accelerometer full scale (m/s^2); default 200 g.",
    "estimator.saturation_fraction": "A channel at or beyond this fraction of full scale is "
                                     "saturated: counted; a gyro channel is used as a "
                                     "measurement and its clipped lobe reconstructed, an "
                                     "accelerometer channel is held at full scale.",
    "estimator.sensor_to_head_rotation": "Row-major 3x3 rotation R with v_head = R v_sensor "
                                         "(head frame: x anterior, y left, z up).",
    "estimator.lever_arm_m": "Position of the sensor relative to the head CG, head frame (m); "
                             "tangential and centripetal terms are compensated with it.",
    "estimator.baseline_duration_s": "Length of the quiet pre-impact window whose mean specific "
                                     "force is taken as gravity + bias (s).",
    "estimator.baseline_quiet_gyro_rad_s": "The baseline window is accepted only if |omega| "
                                           "stays below this (rad/s).",
    "estimator.baseline_quiet_accel_std_m_s2": "... and the specific force's standard deviation "
                                               "stays below this (m/s^2).",
    "estimator.gyro_bias_from_baseline": "Remove the mean gyro over the baseline as bias.",
    "estimator.max_gap_s": "A stamp step longer than this restarts the filter (s).",
    "estimator.variance_floor": "Lower bound of the filter variances.",
    "estimator.dt_cache_size": "Number of distinct sample intervals whose discretization is cached.",
    "segmenter.lin_threshold_m_s2": "Impact trigger on |linear acceleration| at the CG, gravity "
                                    "removed (m/s^2); default 10 g as mouthguards use.",
    "segmenter.ang_threshold_rad_s2": "Impact trigger on |angular acceleration| (rad/s^2).",
    "segmenter.pre_trigger_s": "Samples this long before the trigger belong to the impact (s).",
    "segmenter.quiet_time_s": "The impact ends after this long below both thresholds (s).",
    "segmenter.gap_s": "A stamp gap at least this long ends the impact and restarts the "
                       "filters (s); the bag contract separates impacts by 0.5 s.",
    "segmenter.max_duration_s": "Longest impact (s): guards against a stuck trigger.",
}


def render() -> str:
    """The params file (ROS 2 --params-file form) with the code's defaults and DOCS."""
    import textwrap

    import yaml

    from .node_params import NODE_PARAMS
    from ..core.pipeline import PipelineConfig

    values = {k: v for k, (v, _d) in NODE_PARAMS.items()}
    values.update(PipelineConfig().flat())
    lines = ["# brain_motion_node parameters (ROS 2 params file). Generated from the code's",
             "# defaults by `python -m brain_motion_node.ros.param_docs`; all SI units.",
             "# Use: brain_motion_node --ros-args --params-file config/brain_motion.yaml",
             "#      brain-motion evaluate BAGS -o OUT --params config/brain_motion.yaml",
             "brain_motion:", "  ros__parameters:"]
    group = None
    for key, value in values.items():
        g, _, name = key.rpartition(".")
        if g != group:
            if g:
                lines.append(f"    {g}:")
            group = g
        indent = "      " if g else "    "
        for dl in textwrap.wrap(DOCS[key], 88 - len(indent) - 2):
            lines.append(f"{indent}# {dl}")
        dumped = yaml.safe_dump({name: value}, default_flow_style=True, width=1000).strip()
        lines.append(f"{indent}{dumped[1:-1]}")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.stdout.write(render())
