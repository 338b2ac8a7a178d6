# One message between neighbouring segment nodes (resolver.segment_nodes): segment k
# publishes what it passes downstream on segment_<k>/forward and upstream on
# segment_<k>/backward, one message per round and period. The contents are
# redlink.redundancy.segmented's BaseMessage, TipMessage or PartialSum, flattened
# (redlink.redundancy.segmented.message_values); at most 16 numbers whatever the arm's size.

uint8 BASE=0                      # BaseMessage: x, y, angle, then the joint position moments, all and healthy
uint8 TIP=1                       # TipMessage: dx, dy, dangle, then the lever moments, all and healthy
uint8 PARTIAL_SUM=2               # PartialSum: maximum, joint_rate, then the summed task-space values

uint32 epoch                      # the exchange's epoch it belongs to
int64 sent_period                 # the period in which it was sent
string round                      # the round: position, task_gradient, accelerations (and at ideal exchange newton<i>, rates, null_rates)
uint8 kind                        # one of the constants above
int64 period                      # the period whose joint states it describes
float64[] values                  # the numbers (kind's layout above)
