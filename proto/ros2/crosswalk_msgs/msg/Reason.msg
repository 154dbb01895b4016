# Why the controller is in its mode, with the numbers that decided it. Every float64 is
# NaN when this decision did not use it.
string cause                       # e.g. comfortable_stop_possible, cannot_stop, stale_input, invalid_input
string invalid_field               # the refused perception field when cause is invalid_input, else empty
bool has_pedestrian_id             # whether one pedestrian decided
uint64 pedestrian_id               # that pedestrian's track id (0 when has_pedestrian_id is false)
string state_code                  # jurisdiction whose rule applied
string obligation                  # stop or yield
string zone                        # full_roadway, half_roadway[+lane][+<margin>m], lanes(adjacent=<n>)
float64 distance_to_stop_m         # d at the decision
float64 speed_mps                  # v at the decision
float64 comfort_stop_distance_m    # d_cmf, with the brake delay distance
float64 max_stop_distance_m        # d_max, with the brake delay distance
float64 time_advantage_s           # the pedestrian's time advantage; -inf when standing in the zone
float64 speed_up_clearance_m       # predicted clearance when speeding up
float64 brake_clearance_m          # predicted clearance when braking
float64 speed_up_accel_mps2        # in SPEED_UP, the acceleration it holds
