# One tracked pedestrian, across the road. Lateral position is measured from the ego's
# right curb (0) toward the far curb; negative on the right sidewalk.
uint64 id                    # stable track id
float64 lateral_position_m
float64 lateral_velocity_mps # positive toward the far curb
