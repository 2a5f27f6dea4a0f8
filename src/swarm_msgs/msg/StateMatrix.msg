# The states of one site's robots at one instant: the paper's state matrix
# (X_1..X_N, Y_1..Y_N, Vx_1..Vx_N, Vy_1..Vy_N), one column per robot.
# All arrays have the same length N; column k describes robot ids[k].

int32 NO_LEADER = -1

# stamp: when the states were measured (camera exposure or simulation step), site clock;
# frame_id: the site's arena frame (x east along the arena's long side, y north, z up, metres).
std_msgs/Header header

# The site that measured these states, e.g. "ucla" or "uc".
string site

# Per-site message counter, +1 for every matrix the site publishes; starts at 0.
uint64 seq

# Id of the leader robot when it is one of this site's robots, else NO_LEADER.
int32 leader_id -1

# Robot ids, unique within the site (the tag id for tracked robots).
int32[] ids

# Position of each robot in the arena frame, m.
float64[] x
float64[] y

# Velocity of each robot in the arena frame, m/s.
float64[] vx
float64[] vy

# Heading of each robot in the arena frame, rad, counter-clockwise from +x, in (-pi, pi].
float64[] theta
