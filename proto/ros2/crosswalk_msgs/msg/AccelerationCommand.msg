# The controller's command: published on <vehicle namespace>/crosswalk/command.
std_msgs/Header header       # stamp: the controller's wall clock when it decided
uint64 sequence              # increases with every command to this vehicle
uint64 perception_sequence   # the perception this command answers (the last valid one)
float64 accel_mps2           # longitudinal acceleration to apply
Mode mode
builtin_interfaces/Time valid_until  # apply accel_mps2 until then, on the clock of the perceptions' header stamps; zero: no contract
Fallback fallback                    # what to apply after valid_until
