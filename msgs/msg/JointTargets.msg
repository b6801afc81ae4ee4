# PD position targets for the 12 joints (canonical order), with the gains.
std_msgs/Header header
string[] name
float64[] position
float64[] kp
float64[] kd
# The /joint_states step this answers (lockstep mode waits for it)
uint64 step
