# One person (people_msgs of wg-perception/people, ROS 2 branch: the same fields, in the same order).
# The appliance sends one per shown track with a floor position: name the track id, position and
# velocity on the floor (metres, metres a second; z 0) in the header's frame, reliability the
# tracker's confidence (0..1), tagnames bearing_deg, distance_m, zones, position_std_m with their
# values in tags.
string              name
geometry_msgs/Point position
geometry_msgs/Point velocity
float64             reliability
string[]            tagnames
string[]            tags
