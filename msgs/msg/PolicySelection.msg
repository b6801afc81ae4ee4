# The policy the selector activated.
std_msgs/Header header
string policy_name
# Index of the policy in policies/manifest.toml
uint32 policy_index
# Terrain class the selection answers
string terrain
# True when the class has no specialist and the manifest's default policy serves it
bool fallback
uint32 switch_count
