# What one segment node gives back for a period (resolver.segment_nodes): its joints' new
# setpoint and what the chain's decisions need (the reach test, the speed scaling, the
# report). Published on segment_<k>/reply; the layout is
# redlink.redundancy.segmented.SegmentReply's. period -1: "ready" (its topics are matched).

string tag                        # "mac:<16 hex>": HMAC-SHA256/64 with the run key over the topic name and the rest of the message (redlink_nodes.provenance); empty without a key
uint32 epoch                      # the request's epoch
int64 period                      # the request's period; -1 before the first: the segment is ready
float64[] q                       # its joints' new setpoint (rad)
float64[] qd                      # their rates before the chain's speed scaling (rad/s)
float64[] qdd                     # their accelerations (rad/s^2)
float64 error                     # the pose error its view showed (m, with the posture error in rad)
int64 view_period                 # the period its view of the chain describes
bool damped                       # its Gram matrix was damped (near a singularity)
float64[] totals                  # the chain's sums as it knows them (last reduction round, see SegmentReply)
float64 totals_maximum            # the largest joint-speed ratio |qd|/qd_max along the chain it knows
float64 totals_joint_rate         # the sum of the joint rates it passed on (rad/s)
float64[] task_gradient           # the sum J W grad(objective) it projected (m^3/rad...); empty with gain 0
float64[3] end_effector           # the end-effector pose of its view (x m, y m, phi rad)
float64 w                         # manipulability of J W from its view (m^2)
float64 w_p                       # posture manipulability of J W from its view (m^2)
float64 condition_number          # condition number of J W from its view (dimensionless)
float64 null_squared              # |N qd|^2, the self-motion speed squared ((rad/s)^2)
float64[] free_step                # the step each of its joints would have taken this period with weight 1 (rad): the resolver releases a joint it holds at a limit when this points back inside
