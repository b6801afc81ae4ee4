# PD position targets for the 12 joints (canonical order), with the gains.
std_msgs/Header header
string[] name
float64[] position
float64[] kp
float64[] kd
# The /joint_states step this answers (lockstep mode waits for it)
uint64 step
# What the policy was given for this step: the velocity command after the
# watchdog and the clamp to the policy's trained range, and the policy's name
# ("" when the targets are the hold pose). With these a bag alone replays an episode.
float32 command_vx
float32 command_wz
string policy_name
