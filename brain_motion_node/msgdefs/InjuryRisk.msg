# Injury risk of the current (or last) impact, updated online.
# header.stamp: time of the IMU sample this evaluation is based on.

std_msgs/Header header

# The product's flag: the combined rotation of the three planes (peak_theta_combined)
# over the threshold (docs/risk.md). Latches for the impact; one event per impact.
bool at_risk
# Risk value in [0, 1] from peak_theta_combined (docs/risk.md).
float64 risk

# Peak |theta| of the sagittal plane (about +y) of the impact so far, rad.
float64 peak_theta
# Peer metrics of the impact so far (docs/risk.md): BrIC (dimensionless),
# DAMAGE (dimensionless), HIC15 (dimensionless, acceleration in g, time in s).
float64 bric
float64 damage
float64 hic15
# Peak resultant angular velocity (rad/s) and angular acceleration (rad/s^2).
float64 peak_angular_velocity
float64 peak_angular_acceleration
# Peak resultant linear acceleration at the head CG, gravity removed, m/s^2.
float64 peak_linear_acceleration

# Impact id, counting from 1 in this stream (0 = no impact yet).
uint32 impact_id
# True once the impact has ended (quiet time reached); the last message of an impact.
bool impact_complete
# True if the impact was cut short (stream ended, node restarted, gap) before it ended normally.
bool impact_incomplete

# Per plane (appended in issue 13; peak_theta above is the sagittal plane, about +y):
# peak |theta| of the coronal (about +x) and axial (about +z) models so far, rad.
float64 peak_theta_coronal
float64 peak_theta_axial
# The flag's combined rotation sqrt(sum_i (w_i peak |theta_i|)^2), rad (sagittal
# equivalent; docs/risk.md section 3): at_risk and risk are computed from it.
float64 peak_theta_combined
# Plane with the largest weighted peak, the one that drives the flag:
# "sagittal", "coronal", "axial" ("" before any rotation).
string dominant_plane
