# Example arena: 2.0 x 1.5 m, four 80 mm reference tags near the corners, 40 mm robot tags.
# Arena frame: metres, x along the long side, y across, origin at the corner below reference
# tag 500; headings in rad counter-clockwise from +x. A tag's heading points from its centre
# to the midpoint of its printed top edge. Sizes are the side of the black square.
arena:
  size_m: [2.0, 1.5]
  dictionary: apriltag_36h11
reference_tags:
  - {id: 500, x: 0.06, y: 0.06, theta: 0.0, size_m: 0.08}
  - {id: 501, x: 1.94, y: 0.06, theta: 0.0, size_m: 0.08}
  - {id: 502, x: 1.94, y: 1.44, theta: 0.0, size_m: 0.08}
  - {id: 503, x: 0.06, y: 1.44, theta: 0.0, size_m: 0.08}
# Per robot: heading_offset_rad = robot heading minus tag heading; tag_offset_m = the tag
# centre in the robot frame (x forward, y left); tag_height_m = tag height above the floor
# (parallax corrected when the calibration has camera_matrix).
robot_defaults: {tag_size_m: 0.04, heading_offset_rad: 0.0, tag_offset_m: [0.0, 0.0],
                 tag_height_m: 0.0}
robots:
  - {id: 0}
  - {id: 1}
  - {id: 2}
  - {id: 3}
  - {id: 4}
  - {id: 5}
  - {id: 6}
  - {id: 7}
  - {id: 8}
  - {id: 9, heading_offset_rad: 1.5707963, tag_offset_m: [0.015, 0.0]}
# Tags that are neither reference tags nor listed robots appear in the raw detections only;
# set true to track them as robots with robot_defaults.
track_unlisted_tags: false
