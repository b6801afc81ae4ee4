# Terrain class under the robot, as estimated (or the privileged ground truth).
std_msgs/Header header
# Class name: flat, flat_oil, waves, stepping_stones, boxes; "unknown" for a
# proprioceptive estimate made while the robot does not walk (nothing to select on)
string terrain
# Class id (0 flat, 1 flat_oil, 2 waves, 3 stepping_stones, 4 boxes; 255 unknown)
uint8 class_id
float32 confidence
# Probability per class id
float32[] probabilities
# "ground_truth", "privileged" or "proprioceptive"
string source
