"""``brain_motion_lifecycle_node``: the node as a managed (lifecycle) node.

The same building blocks as the plain node (``node.BrainMotionShell``: parameters,
pipeline, CDR in and out, diagnostics, restart state) driven by the lifecycle transitions
of ``rclpy.lifecycle`` (REP-2002 / ROS 2 managed nodes), for integrators who bring
processing nodes up through their launch system or a lifecycle manager:

- ``configure``: read the parameters, build the pipeline of each sensor of
  ``imu_topics`` (``node.SensorChannel``), create the (lifecycle) publishers, read the
  restart states. A bad parameter fails the transition (one line in
  the log) and the node stays unconfigured.
- ``activate``: subscribe to the IMU topics and start the diagnostics timer; samples are
  processed only while active.
- ``deactivate``: unsubscribe and stop the timer (the pipeline keeps its state: an impact
  still open resumes, or ends by the gap rule when the next sample is more than
  ``segmenter.gap_s`` later), then deactivate the publishers.
- ``cleanup``: save the restart state (an open impact included) and drop the pipeline and
  the publishers; the next ``configure`` resumes from that state as a restarted node does
  (an impact left open is closed as incomplete).
- ``shutdown`` (from any state, and on SIGINT/SIGTERM): if active, end the stream as the
  plain node does at exit (an open impact closed as incomplete and published, last
  diagnostics, accounting in the log); save the state; the process exits.

Run::

    brain_motion_lifecycle_node --ros-args --params-file config/brain_motion.yaml
    ros2 lifecycle set /brain_motion configure   # (ros2cli) or the lifecycle services
    ros2 lifecycle set /brain_motion activate
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy, as node.py

import sys

from rclpy.exceptions import ParameterException
from rclpy.lifecycle import LifecycleNode, State, TransitionCallbackReturn
from rclpy.lifecycle.node import LifecycleNodeMixin

from .node import BrainMotionShell, run_node


class BrainMotionLifecycleNode(BrainMotionShell, LifecycleNode):
    """The managed node; only the transitions differ from ``node.BrainMotionNode``."""

    DEFER_PARAM_ERRORS = True

    def __init__(self, **kwargs):
        super().__init__("brain_motion", **kwargs)
        self._lifecycle_pubs = []
        self._declare_parameters()
        self.configured = False
        self.active = False
        self.finished = False  # shutdown transition done: the process may exit

    # rclpy 7.1's change_state service lets the RCLError of a transition that is not
    # available in the current state (activate while unconfigured) raise out of the
    # executor, which ends the process without a reply; refuse it instead (success false),
    # as rclcpp's lifecycle node does. Overrides LifecycleNodeMixin's private __change_state.
    def _LifecycleNodeMixin__change_state(self, transition_id: int) -> TransitionCallbackReturn:
        sm = self._state_machine
        if transition_id not in {t[0] for t in sm.available_transitions}:
            self.get_logger().warn(f"transition {transition_id} is not available in state "
                                   f"{sm.current_state[1]}: refused")
            return TransitionCallbackReturn.FAILURE
        return LifecycleNodeMixin._LifecycleNodeMixin__change_state(self, transition_id)

    def _make_publisher(self, msg_type, topic, qos):
        pub = self.create_lifecycle_publisher(msg_type, topic, qos)
        self._lifecycle_pubs.append(pub)  # every sensor's and /diagnostics: dropped together
        return pub

    def _drop_outputs(self) -> None:
        for pub in self._lifecycle_pubs:
            self.destroy_lifecycle_publisher(pub)
        self._lifecycle_pubs = []
        self.pub_diag = None
        for c in self.channels:
            c.close()
        self.channels = []

    # -- transitions ----------------------------------------------------------------
    def on_configure(self, state: State) -> TransitionCallbackReturn:
        try:
            self._configure()
        except (ValueError, TypeError, ParameterException) as exc:
            self.get_logger().error(f"configure failed: {exc}")
            self._drop_outputs()
            return TransitionCallbackReturn.FAILURE
        self.configured = True
        self.get_logger().info(f"configured: model {self.model_name}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        ret = super().on_activate(state)  # activates the lifecycle publishers
        self._start_input()
        self.active = True
        return ret

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        self._stop_input()
        self.active = False
        cs = [ch.pipeline.counters() for ch in self.channels]
        self.get_logger().info(f"deactivated: {sum(c['samples_in'] for c in cs)} sample(s) in, "
                               f"{sum(c['processed'] for c in cs)} processed so far"
                               + (f" ({len(cs)} sensors)" if len(cs) > 1 else ""))
        return super().on_deactivate(state)

    def on_cleanup(self, state: State) -> TransitionCallbackReturn:
        self._save_state()
        self._drop_outputs()  # the sensors' pipelines go with their outputs
        self.configured = False
        self.get_logger().info("cleaned up (state saved for the next configure)")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: State) -> TransitionCallbackReturn:
        if self.active:
            self._stop_input()
            self.shutdown()  # the plain node's end of stream, publishers still active
            self.active = False
        else:
            if self.configured:
                self._save_state()
            self.gc_pauses.close()
        self.finished = True
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: State) -> TransitionCallbackReturn:
        self.get_logger().error(f"error in transition from {state.label}")
        if any(c.sub is not None for c in self.channels) or \
                getattr(self, "_diag_timer", None) is not None:
            self._stop_input()
        self.active = False
        return TransitionCallbackReturn.SUCCESS


def _finish(node) -> None:
    if not node.finished:
        node.trigger_shutdown()  # from any primary state: on_shutdown


def main(args=None) -> int:
    return run_node(BrainMotionLifecycleNode, "brain_motion_lifecycle_node", args,
                    done=lambda node: node.finished, finish=_finish)


if __name__ == "__main__":
    sys.exit(main())
