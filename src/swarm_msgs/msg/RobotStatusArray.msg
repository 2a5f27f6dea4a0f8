# Status of every robot a site's driver node serves.

# stamp: when the status was sampled, site clock.
std_msgs/Header header

string site

RobotStatus[] robots
