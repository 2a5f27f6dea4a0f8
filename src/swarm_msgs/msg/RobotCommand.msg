# One robot's command from the swarm controller (or the leader) to its site's driver.

# Robot id, as in StateMatrix.ids.
int32 id

# Desired velocity in the arena frame, m/s (header.frame_id of the enclosing CommandArray).
float64 vx
float64 vy

# The same command as speed and heading: speed = |(vx, vy)| in m/s (>= 0);
# heading = atan2(vy, vx) in rad, counter-clockwise from the arena's +x axis, in (-pi, pi].
float64 speed
float64 heading
