# Health of a site's swarm controller, published at 1 Hz.

# stamp: when the status was computed, site clock.
std_msgs/Header header

string site

# Robots in the last model step, by origin.
uint32 local_robots
uint32 remote_robots

# Whether a fresh leader state was available for the last step.
bool leader_known

# Sites whose latest state was older than the staleness timeout and left out, with their ages (s).
string[] stale_sites
float64[] stale_ages

# Model steps taken, and those skipped for want of fresh local states.
uint64 steps
uint64 skipped_steps
