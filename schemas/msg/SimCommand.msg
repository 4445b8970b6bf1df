# Control of the simulated plant (evaluation and datasets only).
std_msgs/Header header
# reset | pause | resume
string command
# Scene as JSON (the sim/scenes format) or a scene name.
string scene
uint32 seed
