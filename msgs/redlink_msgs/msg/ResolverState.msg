# State of the redundancy resolver after answering one CartesianTarget.
# Units of the manipulability measures are given for a planar arm whose task
# Jacobian has position rows in m/rad and (if the posture is part of the task)
# a posture row in rad/rad.

# Status codes (field `status`)
uint8 STATUS_OK=0                 # solved, all checks passed
uint8 STATUS_UNREACHABLE=1        # target outside the workspace
uint8 STATUS_NEAR_SINGULAR=2      # solved, but the configuration is close to a singularity
uint8 STATUS_AT_LIMIT=3           # solved, but a joint is at its position limit
uint8 STATUS_INVALID_TARGET=4     # target rejected (NaN/inf, bad index, ...)
uint8 STATUS_TOO_FEW_JOINTS=5     # not enough healthy joints left for the task
uint8 STATUS_LOW_TRANSMISSION=6   # solved, but the transmission index is below its threshold

std_msgs/Header header            # stamp: time of the answered target (s, ROS/sim time)

string objective                  # name of the objective optimised (registry name, e.g. "manipulability")
float64 objective_value           # value of that objective at the solution (unit of the objective)
float64 w                         # manipulability sqrt(det(J J^T)) of the position Jacobian (m^2 for a planar 2-row Jacobian)
float64 w_p                       # posture-aware manipulability with the posture row (m^2: rows m, m, 1); NaN where undefined
float64 tau                       # transmission index (dimensionless, 0..1); NaN where undefined (e.g. serial chains)
float64 condition_number          # condition number of the task Jacobian (dimensionless, >= 1; inf at a singularity)
float64 null_space_velocity       # norm of the self-motion (I - J+ J) qd in the setpoint (rad/s); 0 for methods without a null-space term
float64[] redundant_parameters    # redundant parameters chosen by the resolver, e.g. self-motion angles (rad)
uint32 iterations                 # solver iterations used (dimensionless count)
float64 solve_time                # wall-clock time spent solving (s)
uint8 status                      # one of the STATUS_* constants above
string status_text                # human-readable explanation of status (empty when STATUS_OK)
uint32 index                      # index of the CartesianTarget this state answers (dimensionless)
