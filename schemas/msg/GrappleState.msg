# Grapple opening and held-log count estimated from the crane camera (chapter 5).
std_msgs/Header header
# Distance between the tong tips, cm (the thesis' -72.8..146.2 cm range).
float64 opening_cm
float64 opening_confidence
uint8 log_count
float64 count_confidence
float64[] count_probabilities
