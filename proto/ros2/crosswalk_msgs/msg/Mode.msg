# The controller's mode for one vehicle (the paper's four, and FAIL_SAFE).
uint8 UNSPECIFIED = 0
uint8 DRIVING = 1       # keep the speed limit
uint8 YIELDING = 2      # stop at the stopping point at the comfort deceleration
uint8 HARD_BRAKING = 3  # stop at the stopping point harder than the comfort deceleration
uint8 SPEED_UP = 4      # cannot stop in time: leave the crosswalk quickly
uint8 FAIL_SAFE = 5     # input stale or invalid: brake

uint8 value
