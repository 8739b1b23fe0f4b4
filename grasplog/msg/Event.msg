# An operator or experiment event.
std_msgs/Header header
# placement_start, placement_end, touch_point, grasp_result or note.
string kind
int32 placement_id
int32 point_id
# Pixel the event refers to (NaN when none).
float64[2] pixel_uv
# Measured position in base_link (m, NaN when none).
float64[3] position_base_m
string text
