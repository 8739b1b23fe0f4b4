# One object's distance along the optical axis by every imputation method (m).
uint32 instance_id
string[] method_names
# NaN where a method had no valid pixel.
float64[] method_depths_m
string chosen_method
float64 depth_m
# Share of the mask's pixels with a measured depth (0..1).
float64 valid_fraction
# Ground truth when known, else NaN.
float64 true_depth_m
