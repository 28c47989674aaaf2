# What one agent of a dmpc fleet records after step k (for the fleet's recorder): the state it reached,
# the input it applied, the solver's outcome, and what its robot's watchdog saw.

# stamp: the sample time of the state the step started from; frame_id: the fleet's world frame.
std_msgs/Header header
# The run's identity.
string run_id
# The agent, 0..N-1.
int32 agent
# The step k.
uint32 step
# Per-sender sequence number, from 1.
uint64 seq
# State after the step, x(k+1), length n.
float64[] x
# Shared output after the step, y(k+1), length p.
float64[] y
# Input applied over the step, u(k), length m.
float64[] u
# Input increment u(k) - u(k-1), length m.
float64[] du
# Solver status of the step ("solved", "held", a solver's failure status, ...).
string status
# Solver time of the step, s.
float64 solve_time
# Solver iterations of the step.
uint32 iterations
# Whether the fallback plan was applied (the solver's plan was not usable).
bool fallback
# Whether the agent took part in the step.
bool alive
# Per-step values of the controller and the transport (message ages, step_time, lag, ...).
Extra[] extras
# Odometry samples refused since the start of the run (non-finite, stamp going backwards, wrong frame).
uint32 odom_refused
# Whether a zero command was sent this step (stale odometry, or no decision in time).
bool watchdog
# Age of the odometry the step used, s; NaN when the agent has none.
float64 odom_age
