# Health of one bridge link between this site and a peer site, published at 1 Hz.

# stamp: when these statistics were computed, local clock.
std_msgs/Header header

# This site and the peer site at the other end of the link.
string site
string peer

# True while the link is up (handshake done, heartbeats arriving).
bool connected

# State matrices sent to the peer and received from it since the bridge started.
uint64 sent
uint64 received

# Received-side anomalies, from the peer's sequence numbers: never seen (gaps), seen twice,
# arrived after a later one.
uint64 lost
uint64 duplicates
uint64 reordered

# Matrices dropped from a full send buffer (oldest first) instead of blocking the ROS side.
uint64 dropped_overflow

# Times the link was (re)established.
uint32 connects

# One-way transfer delay of received matrices, peer send time to local receive time,
# corrected by clock_offset, s. Statistics over the last window of messages.
float64 delay_last
float64 delay_mean
float64 delay_p50
float64 delay_p95
float64 delay_max

# Last measured round-trip time of an echo, s.
float64 rtt

# Estimated peer clock minus local clock, s (NTP-style, from the echo with the smallest RTT).
float64 clock_offset
