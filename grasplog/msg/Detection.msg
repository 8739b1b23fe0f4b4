# One object instance found in a colour frame.
# Box in pixels: x0, y0 inclusive; x1, y1 exclusive.
uint32 instance_id
int32 x0
int32 y0
int32 x1
int32 y1
# Category (long, circle, columnar, blade) and subcategory (long, hollow, solid,
# plain, with_handle, blade_with_grasp, round_grasp) of DESIGN.md section 4.
string category
string subcategory
# Model-specific class name (for example "bottle"); empty when none.
string class_name
float32 score
# Full-frame mask as run lengths over the row-major pixels of the frame
# (DetectionArray width x height), alternating background and object runs,
# starting with a (possibly empty) background run.
uint32[] mask_rle
