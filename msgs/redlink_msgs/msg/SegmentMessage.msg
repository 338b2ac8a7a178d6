# Messages between neighbouring segment nodes (resolver.segment_nodes), one period's: segment
# k publishes what it passes downstream on segment_<k>/forward and upstream on
# segment_<k>/backward. Each entry is redlink.redundancy.segmented's BaseMessage,
# TipMessage or PartialSum, flattened (redlink.redundancy.segmented.message_values; at most
# 16 numbers whatever the arm's size). A period's messages go as one batch when no neighbour
# needs them within the period (resolver.segment_delay >= 1, after an epoch's first period);
# else each goes at once, a batch of one.

uint8 BASE=0                      # BaseMessage: x, y, angle, then the joint position moments, all and healthy
uint8 TIP=1                       # TipMessage: dx, dy, dangle, then the lever moments, all and healthy
uint8 PARTIAL_SUM=2               # PartialSum: maximum, joint_rate, then the summed task-space values

string tag                        # "mac:<16 hex>": HMAC-SHA256/64 with the run key over the topic name and the rest of the message (redlink_nodes.provenance); empty without a key
uint32 epoch                      # the exchange's epoch they belong to
int64 sent_period                 # the period in which they were sent
string[] rounds                   # per entry, the round: position, task_gradient, accelerations (at ideal exchange also newton<i>, rates, null_rates)
uint8[] kinds                     # per entry, one of the constants above
int64[] periods                   # per entry, the period whose joint states it describes
uint32[] sizes                    # per entry, how many of `values` are its numbers
float64[] values                  # the entries' numbers, one after the other (each kind's layout above)
