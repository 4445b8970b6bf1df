# Progress of a motion request.
std_msgs/Header header
uint64 request_id
string action
# the current phase: above_target | descend | close | press | creep | lift | transfer | lower | open | return | look | face | done
string phase
# running | done | refused | failed
string state
string reason
