# One sample of a scalar signal (steering-wheel torque, wheel angle, speed, ...),
# in the spirit of Autoware's *Stamped messages.
#
# The unit is NOT part of the message: it is given by the topic the message is
# published on (each topic documents its unit, e.g. a torque topic in N*m, an
# angle topic in rad). Always SI units.

# stamp: time the sample was taken (sim time or wall time of the source);
# frame_id: unused, leave empty.
std_msgs/Header header

# Sample value, in the unit of the topic.
float64 value
