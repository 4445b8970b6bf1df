# Request from the cycle coordinator to the trajectory service.
std_msgs/Header header
uint64 request_id
# grasp | unload | release | look | face | home | stop
# grasp: take the log at grasp.position (base frame, m, on the logs' top surface), tongs closing
#   across grasp.yaw.
# unload: carry the load over the bunk and lower it until the grasp centre is at grasp.position
#   (base frame, m: over the bunk's bed between the stakes, not below the bed), the tong hinge
#   axis pointing along grasp.yaw (directed, not modulo pi: 0 = along base x, pi = against it, so
#   that a load held off its centre can be placed by it); grasp.position all zeros: the bed's
#   centre, along the bunk. The load stays held there until a release.
# release: open the tongs where they are, rise, and return home, or to the look pose at
#   return_slew when it is finite; grasp is not read.
# look: slew to grasp.yaw with the boom at its home pose, for the crane camera (rad, clamped into
#   Table 4.2; the tongs keep what they do).
# face: turn the held load where it hangs so that the tongs' opening faces the crane camera (to
#   count it), and grasp.yaw rad past that (0: facing; a second view of an unsure count); the
#   rest of grasp is not read.
# home: return to the home pose. stop: stop the motion in progress.
# A refusal's reason says "unreachable" when the crane cannot reach a pose, "collision" when the
# collision model or the path planner blocks it.
string action
Grasp grasp
# release: where the crane goes after the drop: the look pose slewed to this (rad); NaN: home.
float64 return_slew
