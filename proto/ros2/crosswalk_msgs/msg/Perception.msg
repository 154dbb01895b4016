# What the vehicle perceives at one instant: published on <vehicle namespace>/crosswalk/perception.
# The vehicle is the topic's namespace (/car_1/crosswalk/perception is vehicle car_1).
std_msgs/Header header        # stamp: when the perception was taken
uint64 sequence               # increases with every perception; older or repeated ones are dropped
float64 distance_to_stop_m    # front bumper to the stopping point, positive before it
float64 speed_mps             # ego speed, never negative
uint32 lane                   # the ego's lane, 0 at the right curb
RoadGeometry road
string state_code             # jurisdiction whose rule applies: USPS two-letter code or DC
PedestrianTrack[] pedestrians # at most 32; more are refused
