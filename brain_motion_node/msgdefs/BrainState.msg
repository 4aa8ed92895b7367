# Estimated relative rotation of the brain inside the skull: theta* = sagittal plane
# (about +y), then the coronal and axial planes (fields at the end, issue 13).
# Frame: header.frame_id is the head frame (origin head CG, x anterior, y left, z superior).
# header.stamp is the time of the IMU sample that produced this state.

std_msgs/Header header

# Relative brain rotation about the head +y axis (brain w.r.t. skull), rad.
float64 theta
# Its rate, rad/s.
float64 theta_rate
# Variance of theta, rad^2, propagated from the skull-kinematics filter.
float64 theta_variance

# The skull kinematics that drove the model (sagittal, about +y, as estimated).
# rad/s
float64 skull_angular_velocity
# rad/s^2
float64 skull_angular_acceleration
# Specific force at the head CG in the head frame (x and z), m/s^2, gravity included.
float64 skull_specific_force_x
float64 skull_specific_force_z

# Impact this sample belongs to (0 = none / between impacts).
uint32 impact_id

# Model id, e.g. "laksari2015-1dof-constrained/subject1".
string model

# The coronal (about head +x) and axial (about head +z) planes, the same kind of model
# with per-plane parameters (docs/model.md, section 10). theta, theta_rate and
# theta_variance above stay the sagittal values (about +y). Appended in issue 13.
# rad
float64 theta_coronal
float64 theta_axial
# rad/s
float64 theta_rate_coronal
float64 theta_rate_axial
# rad^2
float64 theta_variance_coronal
float64 theta_variance_axial
