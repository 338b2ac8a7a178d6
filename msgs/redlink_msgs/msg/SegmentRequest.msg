# What the redundancy resolver hands one segment node at the start of a period, when the
# segmented method runs one node per segment (resolver.segment_nodes): the segment's own
# joints' setpoint and health, the target, and gradient projection's settings. Published on
# segment_<k>/request; the layout is redlink.redundancy.segmented.SegmentRequest's.

string tag                        # "mac:<16 hex>": HMAC-SHA256/64 with the run key over the topic name and the rest of the message (redlink_nodes.provenance); empty without a key
uint32 epoch                      # counts the exchange's (re)starts; a segment forgets its memory on a new one
int64 period                      # the period being solved (counted from the resolver's reset)
int64 epoch_start                 # the first period of this epoch: a message due from before it is read from the same period
float64[] q                       # the segment's joints' setpoint at the start of the period (rad)
float64[] qd                      # their rates (rad/s)
float64[] weights                 # their health: 1 healthy, 0 failed (locked or limp)
float64[3] resolved_for           # the target pose (x m, y m, phi rad) that q was resolved for
float64[3] target                 # this period's target pose (x m, y m, phi rad)
float64[] task_rate               # target velocity (m/s, m/s[, rad/s with the posture])
float64[] task_acceleration       # target acceleration (m/s^2, m/s^2[, rad/s^2])
bool posture                      # the posture phi is part of the task
bool posture_objective            # the objective is posture_manipulability (else manipulability)
float64 dt                        # time since the previous target (s)
float64 gain                      # null-space gain k of k*grad(objective) (1/s)
float64 damping                   # damped least squares lambda_max (m/rad)
float64 singular_epsilon          # singular value below which the inverse is damped (m/rad)
int32 newton_iterations           # Newton passes per period at ideal exchange (dimensionless)
