# One sample of a Cartesian (task-space) trajectory for a planar link mechanism.
# Published by the trajectory generator, consumed by the redundancy resolver.
# Frame: the mechanism's planar base frame (header.frame_id), x to the right, y up,
# phi measured counter-clockwise from the x axis.

std_msgs/Header header    # stamp: time of the sample (s, ROS/sim time); frame_id: base frame

# Position of the end effector
float64 x                 # end-effector x position (m)
float64 y                 # end-effector y position (m)
float64 phi               # end-effector posture / orientation angle (rad); ignored unless phi_specified

# Velocity
float64 x_dot             # x velocity (m/s)
float64 y_dot             # y velocity (m/s)
float64 phi_dot           # posture angular velocity (rad/s)

# Acceleration
float64 x_ddot            # x acceleration (m/s^2)
float64 y_ddot            # y acceleration (m/s^2)
float64 phi_ddot          # posture angular acceleration (rad/s^2)

bool phi_specified        # true: the posture phi is part of the task (3-DOF task); false: position only (2-DOF task)
uint32 index              # sample number along the trajectory (0-based, dimensionless)
bool final                # true on the last sample of the trajectory
