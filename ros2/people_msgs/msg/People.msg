# The people around the robot (people_msgs of wg-perception/people, ROS 2 branch). header.stamp: the
# frame's capture time; header.frame_id: the frame the positions are in (ros2.people_frame).
std_msgs/Header header
people_msgs/Person[] people
