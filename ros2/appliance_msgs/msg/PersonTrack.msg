# One person tracked by the 360-degree appliance in one frame (GET /tracks' track, in ROS 2 types).
# Directions are in the camera's panorama: yaw 0 is the camera's forward, positive to the right
# (clockwise seen from above, the opposite of REP-103's yaw), pitch positive up; degrees, as the API gives them.

# The track's id: one person keeps it all the way round, across the seam.
uint32 id
# The box's centre in the current frame, degrees: yaw -180..180, pitch -90..90.
float64 yaw_deg
float64 pitch_deg
# The same direction in the world (relative to the heading at start, or to the pushed heading), degrees.
float64 world_yaw_deg
float64 world_pitch_deg
# The box's angular size, degrees.
float64 width_deg
float64 height_deg
# x, y, w, h in panorama pixels (x in [0, image width); x + w > width across the seam).
float64[4] box
# The tracker's confidence, 0..1.
float64 confidence
# Frames since the track started.
uint32 age
# Whether the floor position below is known (mount.height_m set and a usable box); when false they are 0.
bool has_ground
# Where the person stands, metres, REP-103 axes: x forward of the camera, y to its left.
float64 x_m
float64 y_m
# The same in the world frame (the start's or the pushed heading, plus the pushed position), metres.
float64 world_x_m
float64 world_y_m
# One standard deviation of the floor position, metres.
float64 ground_uncertainty_m
