# Mode of every joint of the simulated manipulator (actuator failures, lecture §1.1 (3):
# "no problem if a few actuators will be broken down"). Published by manipulator_sim on
# /joint_modes whenever a mode changes (a scheduled failure from sim.failures or a request
# to the /manipulator_sim/fail_joint service), transient-local: a late subscriber gets every
# change. The resolver and the controller follow it; the arrays are indexed like joint_names.

# Mode codes (field `modes`)
uint8 HEALTHY=0                   # the actuator applies the commanded torque
uint8 LOCKED=1                    # seized: the joint is held at its angle (zero velocity), no motor torque
uint8 LIMP=2                      # actuator lost: zero motor torque, the joint moves freely under the dynamics

std_msgs/Header header            # stamp: the control step from which these modes hold (s, ROS/sim time)
string[] joint_names              # names of the joints, as in /joint_states
uint8[] modes                     # mode of each joint from this step on: one of the constants above
float64[] position                # joint angles at this step, after the change (rad): where a locked joint is held
uint32 index                      # control step k of the change, stamp = k*dt (dimensionless)
string reason                     # what changed and why, e.g. "joint 2 locked by sim.failures[0] = '2:locked@2.0'"
