# A command for the arm as the plan stage produced it and the safety envelope judged it.
std_msgs/Header header
uint32 sequence
# move_joints, move_cartesian, gripper or stop.
string kind
string[] joint_names
float64[] target_rad
bool has_pose
# Target pose of the gripper frame in base_link (move_cartesian).
geometry_msgs/Pose pose_base
# Opening for gripper commands (m); NaN when not applicable.
float64 gripper_width_m
float64 max_velocity_rad_s
# False when refused by the safety envelope; reason says why.
bool accepted
string reason
uint32 instance_id
