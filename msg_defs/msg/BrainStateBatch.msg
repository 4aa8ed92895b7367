# The states of one burst of IMU samples (a sensor FIFO read out at once), in sample order.
# Every element is exactly the BrainState the per-sample topic carries for that sample.
# header.stamp is the stamp of the last (newest) state; header.frame_id the head frame.

std_msgs/Header header
BrainState[] states
