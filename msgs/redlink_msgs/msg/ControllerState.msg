# Joint-space controller state in reference / feedback / error / output form
# (as control_msgs in ros2_controllers). All arrays are indexed like joint_names.

std_msgs/Header header              # stamp: time of the control step (s, ROS/sim time)
string[] joint_names                # names of the controlled joints

float64[] reference                 # desired joint position q_d (rad)
float64[] reference_velocity        # desired joint velocity qd_d (rad/s)
float64[] reference_acceleration    # desired joint acceleration qdd_d (rad/s^2)
float64[] feedback                  # measured joint position q (rad)
float64[] feedback_velocity         # measured joint velocity qd (rad/s)
float64[] error                     # position error q_d - q (rad)
float64[] error_velocity            # velocity error qd_d - qd (rad/s)
float64[] output                    # commanded joint torque after saturation (N*m)
bool[] saturated                    # true where the commanded torque was clipped to its limit
uint32 index                        # index of the CartesianTarget being tracked (dimensionless)
