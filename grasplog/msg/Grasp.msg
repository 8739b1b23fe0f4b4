# A parallel-jaw grasp on one object. header.stamp is the colour frame's stamp.
std_msgs/Header header
uint32 instance_id
# Grasp centre in colour pixels.
float64 center_u
float64 center_v
# Closing-axis direction in the image, from +u towards +v, in [-pi/2, pi/2) rad.
float64 angle_rad
# Opening needed along the closing axis (m) and in pixels; jaw width (m).
float64 width_m
float64 width_px
float64 jaw_m
# Distance along the optical axis (m).
float64 depth_m
string category
string subcategory
# Name of the rule that produced the grasp (for example "long.lsd").
string rule
float64 quality
# False when wider than the gripper's opening limit.
bool feasible
# Pose of the gripper frame in the camera frame and in base_link, when located.
bool has_pose_camera
geometry_msgs/Pose pose_camera
bool has_pose_base
geometry_msgs/Pose pose_base
