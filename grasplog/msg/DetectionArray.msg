# Every instance found in one colour frame; header.stamp is the frame's capture stamp.
std_msgs/Header header
uint32 width
uint32 height
Detection[] detections
