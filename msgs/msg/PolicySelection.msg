# The policy the selector activated.
std_msgs/Header header
string policy_name
# Index of the policy in policies/manifest.toml
uint32 policy_index
# Terrain class the selection answers; "unknown" when no estimate arrives, "uncertain"
# when the blind estimate is under the selector's min_confidence
string terrain
# True when the manifest's default policy serves: the class has no specialist, or the
# estimate is lost or unsure
bool fallback
uint32 switch_count
