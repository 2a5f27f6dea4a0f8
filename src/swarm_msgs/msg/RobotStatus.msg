# Driver-side status of one robot.

# Robot id, as in StateMatrix.ids.
int32 id

# Driver implementation, e.g. "microcar", "khepera3", "fake".
string driver

# True while the driver's link to this robot works.
bool connected

# True while the watchdog holds the robot stopped for want of a fresh command.
bool watchdog_stopped

# Age of the last command received for this robot, s (+inf when none yet).
float64 command_age

# The last command applied, arena frame, m/s.
float64 command_vx
float64 command_vy

# The actuation sent for it, named per driver (e.g. speed_mps and steering_rad for a
# micro-car, left_mps and right_mps for a Khepera III).
string[] actuation_names
float64[] actuation

# Last error for this robot, empty when none.
string error
