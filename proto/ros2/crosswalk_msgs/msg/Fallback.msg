# What the vehicle applies once its command has expired, if no fresher command has come
# (crosswalk.v1.Fallback; the contract is SPEC section 5.5, docs/spec.md).
uint8 UNSPECIFIED = 0
uint8 STOP = 1   # brake to a stop: at the stopping point where the tyres allow it
uint8 CLEAR = 2  # too late to stop: hold the speed-up (or the speed) until clear of the crosswalk

uint8 kind
float64 accel_mps2               # acceleration to apply from the command's valid_until
builtin_interfaces/Time until    # then the vehicle's own fail-safe brake
