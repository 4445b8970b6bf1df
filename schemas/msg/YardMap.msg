# The yard map: every log seen around the crane, fused over views in the base frame. One owner
# (the cycle coordinator) keeps it; clustering picks piles from its logs.
std_msgs/Header header
# Logs still to load: seen, within reach, not given up on. Log.id is the map's id.
Log[] logs
# Logs left in the yard, each with the reason ("beyond reach: 8.9 m from the slew axis",
# "grasp refused: ...", "missed twice").
Log[] left
string[] left_reasons
# Bearing sectors of the reachable area (centre bearing about the slew axis, rad), the sim/wall
# time each was last seen and whether it is clear: seen empty since it last changed.
float64[] sector_bearings
float64[] sector_seen
bool[] sector_clear
# Every sector clear and no log left to load.
bool area_clear
