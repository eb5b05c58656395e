# Status of the online driver-profile estimator, published on every state
# change and periodically.

# No input signals received yet.
string STATE_WAITING="waiting"
# Receiving samples; the identification window is not full yet.
string STATE_BUFFERING="buffering"
# A fit is running on a full window.
string STATE_FITTING="fitting"
# The last fit was accepted and a DriverProfile was published.
string STATE_PUBLISHED="published"
# The last fit was rejected (e.g. insufficient excitation or poor VAF).
string STATE_REJECTED="rejected"

# stamp: time of this status; frame_id unused.
std_msgs/Header header

# One of the STATE_* constants.
string state

# Human-readable detail (e.g. why a fit was rejected); may be empty.
string message

# Number of samples currently buffered (count).
uint32 buffered_samples

# Fraction of the identification window that is filled, 0..1 (dimensionless).
float64 window_fill

# Number of fits completed since start (count), accepted or rejected.
uint32 fits_done

# Number of those fits that were rejected (count).
uint32 fits_rejected
