# All tags detected in one camera frame.

# stamp: the frame's capture time, site clock; frame_id: the arena frame.
std_msgs/Header header

TagDetection[] detections
