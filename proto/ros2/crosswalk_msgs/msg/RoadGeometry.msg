# The road at the crosswalk.
uint32 lanes              # lanes across the road, both directions
float64 lane_width_m
float64 crosswalk_width_m
