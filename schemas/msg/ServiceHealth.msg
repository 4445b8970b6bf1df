# Answer of a service's health queryable.
std_msgs/Header header
string service
# starting | ok | degraded | stopping
string status
uint64 messages_in
uint64 messages_out
uint64 malformed
uint64 errors
float64 last_processing_ms
float64 uptime_s
string detail
