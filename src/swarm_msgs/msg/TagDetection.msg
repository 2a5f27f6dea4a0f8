# One tag seen by one overhead camera, mapped to the arena floor.

# Tag id in the configured dictionary (AprilTag 36h11 by default).
int32 id

# Name of the camera that saw it.
string camera

# The four corners in image pixels, in the detector's order (top-left, top-right,
# bottom-right, bottom-left of the printed tag): u0, v0, u1, v1, u2, v2, u3, v3.
float64[8] corners_px

# Tag centre in the arena frame, m, and heading of its printed top edge, rad
# (counter-clockwise from +x), before any per-robot offset.
float64 x
float64 y
float64 theta

# Covariance of (x, y, theta), row-major 3x3, m^2 / m rad / rad^2.
float64[9] covariance
