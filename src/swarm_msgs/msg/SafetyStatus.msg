# Health and interventions of a site's safety filter (swarm_control/safety_filter), published
# at status_rate_hz and at once whenever the operator stop or the staleness changes.

# stamp: when the status was computed, site clock; frame_id: the site's arena frame.
std_msgs/Header header

string site

# True while the operator stop holds every robot of the site (safety/stop).
bool stopped

# True while the site's states are older than the staleness timeout (every robot stopped);
# stale_ids: the robots held for stale states now (the whole site, or robots missing from them).
bool stale
int32[] stale_ids

# Robots known from the states, and robots commanded in the last period.
uint32 robots
uint32 commanded

# Interventions since the node started, one per robot command changed (a robot in several
# kinds at once counts in each): kept apart from another robot (pair), kept inside the arena
# (wall), slowed to the speed limit (speed), stopped for stale states (stale), stopped by the
# operator (stopped).
uint64 pair_interventions
uint64 wall_interventions
uint64 speed_interventions
uint64 stale_interventions
uint64 stopped_interventions

# Periods filtered, and those where the constraints could not all be met (robots stopped).
uint64 periods
uint64 infeasible_periods

# Smallest body-to-body clearance between two robots of the site seen since the start
# (centre distance minus both body radii), m; +inf before two robots were seen.
float64 min_clearance_m
