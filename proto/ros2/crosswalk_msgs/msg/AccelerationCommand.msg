# The controller's command: published on <vehicle namespace>/crosswalk/command.
std_msgs/Header header       # stamp: the controller's wall clock when it decided
uint64 sequence              # increases with every command to this vehicle
uint64 perception_sequence   # the perception this command answers (the last valid one)
float64 accel_mps2           # longitudinal acceleration to apply
Mode mode
