# Every person tracked in one frame. header.stamp: the frame's capture time; header.frame_id: ros2.frame_id.
std_msgs/Header header
# The update's number (the same as GET /tracks' seq and the WebSocket message's).
uint32 seq
# The panorama's size in pixels, which the boxes refer to.
uint32 image_width
uint32 image_height
PersonTrack[] tracks
