# A change of the controller's mode: published on <vehicle namespace>/crosswalk/mode
# (reliable, transient local: a late subscriber gets the current mode).
std_msgs/Header header       # stamp: the controller's wall clock at the change
Mode from_mode
Mode to_mode
Reason reason
