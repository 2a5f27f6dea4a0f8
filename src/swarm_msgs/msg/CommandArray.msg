# Commands for some or all of one site's robots. A driver applies each entry to the robot
# with that id and keeps the last command of robots not listed until its watchdog expires.

# stamp: when the commands were computed, site clock; frame_id: the arena frame of vx, vy.
std_msgs/Header header

# The site whose robots these commands are for.
string site

RobotCommand[] commands
