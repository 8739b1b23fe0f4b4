# Grasp candidates of one frame; target_id is the chosen object (0 = none).
std_msgs/Header header
Grasp[] grasps
uint32 target_id
