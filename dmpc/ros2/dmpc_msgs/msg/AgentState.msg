# What one agent (or the leader) of a dmpc fleet broadcasts at one step: dmpc.messages.StateMessage.

# Sender id of the leader.
int32 LEADER=-1

# stamp: the sample time of the state; frame_id: the fleet's world frame.
std_msgs/Header header
# The run's identity: a member takes no other run's messages.
string run_id
# Sender: 0..N-1, or LEADER.
int32 agent
# Step k at which the state was sampled.
uint32 step
# Per-sender sequence number, from 1.
uint64 seq
# Controller kind of the sender ("linear-mpc", "unicycle-nmpc", "fixed-time", "leader", ...).
string kind
# x(k), length n.
float64[] state
# The shared output y(k) = C x(k), length p; empty when the output is the state.
float64[] output
# Rows of the plan (the prediction horizon Hp); 0 without a plan.
uint32 horizon
# Predicted states x(k+1..k+Hp), row-major (horizon, n); empty without a plan.
float64[] plan
# Predicted outputs, row-major (horizon, p); empty when there is no plan or the output is the state.
float64[] output_plan
# Controller-specific values sent with the state.
Extra[] extras
