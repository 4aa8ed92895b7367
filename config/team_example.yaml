# A team for launch/team.launch.py: one brain_motion_node serves every athlete's sensor.
# imu_topic defaults to /<name>/head/imu; outputs go to /<name>/brain/...
athletes:
  - name: a07
  - name: a11
  - {name: a23, imu_topic: /a23/head/imu}
