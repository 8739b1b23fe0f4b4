# Per-object depths of one frame; target_id is the nearest object (0 = none).
std_msgs/Header header
ObjectDepth[] objects
uint32 target_id
