# Steering-model parameters of one driver, identified over one time window
# (source = SOURCE_ESTIMATE, kind = KIND_WINDOW), pooled over the windows of the
# current driver's stint (source = SOURCE_ESTIMATE, kind = KIND_ACCUMULATED), or the
# true parameters of a simulated driver (source = SOURCE_GROUND_TRUTH, fit_kind =
# FIT_NONE, kind empty).
#
# The arrays parameter_names / values / standard_errors / unidentifiable have
# one entry per model parameter, in the same order; combination_names /
# combination_values / combination_standard_errors likewise one entry per
# identifiable parameter combination. Parameter names and their units are
# defined by the steering model (package steer_model); values are SI.

# Where the profile comes from.
string SOURCE_ESTIMATE="estimate"
string SOURCE_GROUND_TRUTH="ground_truth"

# Model structure the parameters belong to.
string MODEL_FULL="full"
string MODEL_SIMPLIFIED="simplified"

# How the fit was done.
# global: global optimisation from scratch; warm_start: local refinement
# started from the previous window's estimate; none: ground truth, no fit.
string FIT_GLOBAL="global"
string FIT_WARM_START="warm_start"
string FIT_NONE="none"

# Which measured output(s) the parameters were identified from.
string OUTPUT_TORQUE="torque"
string OUTPUT_WHEEL_ANGLE="wheel_angle"
string OUTPUT_BOTH="both"

# stamp: end of the identification window of the hop that published the profile
# (kind window: equals window_end; kind accumulated: the newest window the pool was
# tested against, at or after window_end, the end of the newest pooled data; ground
# truth: the time from which the driver drives); frame_id unused.
std_msgs/Header header

# One of the SOURCE_* constants.
string source

# One of the MODEL_* constants: "full" or "simplified".
string model

# Parameter names as defined by the model (no units in the names).
string[] parameter_names

# Parameter values, each in the SI unit the model defines for that parameter.
float64[] values

# One-sigma standard errors, same unit as the value; NaN when unidentifiable.
float64[] standard_errors

# True when the parameter cannot be identified from this window's data.
bool[] unidentifiable

# Names of identifiable parameter combinations (e.g. products or ratios).
string[] combination_names

# Values of those combinations, in the unit implied by the combination.
float64[] combination_values

# One-sigma standard errors of the combinations, same unit; NaN if unknown.
float64[] combination_standard_errors

# Variance accounted for by the fitted model, in percent (100 = perfect fit):
# for the steering torque output ...
float64 vaf_torque
# ... and for the wheel angle output. NaN when that output was not fitted.
float64 vaf_wheel_angle

# Start and end of the identification window (same clock as header.stamp). Kind
# accumulated: window_start is the stint's start (equals stint_start) and window_end the
# end of the newest pooled window.
builtin_interfaces/Time window_start
builtin_interfaces/Time window_end

# Number of samples in the window (count); kind accumulated: in the pooled windows.
uint32 sample_count

# True when the input excitation in the window was judged sufficient.
bool excitation_ok

# Wall-clock time the fit took, in seconds (0 for ground truth).
float64 fit_wall_time

# One of the FIT_* constants.
string fit_kind

# One of the OUTPUT_* constants: "torque", "wheel_angle" or "both".
string identified_output

# How an estimate was made (one of the METHOD_* constants); empty for ground truth.
# closed-loop: the driver alone by prediction error (consistent with remnant and
# wind); thesis: output error of the thesis's identification structure.
string METHOD_CLOSED_LOOP="closed-loop"
string METHOD_THESIS="thesis"
string method

# Closed-loop method: VAF in percent when the fitted driver drives the window's
# road in closed loop from the curvature alone (no wind, no remnant): how
# human-like the profile is, for the torque, the wheel angle and the lateral
# error. NaN for the thesis method, for ground truth, or when the fitted driver
# does not keep the lane stably.
float64 vaf_closed_loop_torque
float64 vaf_closed_loop_wheel_angle
float64 vaf_closed_loop_lateral_error

# Factor (>= 1) the standard errors were multiplied by because the fit's
# innovations were not white (1: white, or no fit).
float64 std_inflation

# The vehicle the profile was identified with or simulated on: a steer_model vehicle
# name (thesis-sedan, compact-hatchback, a vehicle file's name; custom for parameters
# without one). Empty when the source does not say.
string vehicle

# Speed [m/s] at which the combinations hold (G = K_r V + K_t in G*K_p, G*K_c): the
# window's mean speed when it changes, else its constant speed. 0 when unknown.
float64 reference_speed

# Slowest and fastest speed of the window's samples [m/s] (equal at a constant speed).
float64 speed_min
float64 speed_max

# One entry per parameter: true where the window determines it (identifiable and known to
# the estimator's relative standard error limit, 30 % by default). At a constant speed
# K_p, K_c and K_r are not determined, only their combinations; a speed that changes can
# separate them. Empty for ground truth.
bool[] determined

# The measurements the vehicle observer used: lateral_error and any of yaw_rate,
# heading_error, lateral_acceleration. Empty for ground truth and the thesis method.
string[] sensors

# Samples of the window slower than the estimator's minimum speed, left out of the fit
# (count).
uint32 excluded_samples

# What the profile is (one of the KIND_* constants; empty for ground truth).
# window: one window's own fit; accumulated: the current driver's windows since the
# stint began pooled by their information (non-overlapping windows only; the estimator's
# parameter accumulate; steer_estimator.accumulate). The values, standard errors and
# combinations are then the pool's (full model: K_r is the newest window's reference,
# K_p and K_c follow from the pooled G*K_p, G*K_c); the VAF, std_inflation, determined,
# sensors and speed fields are the newest window's.
string KIND_WINDOW="window"
string KIND_ACCUMULATED="accumulated"
string kind

# Seconds of the current driver's data behind the profile [s]: the pooled windows'
# lengths (kind accumulated) or the window's length (kind window); 0 for ground truth.
float64 accumulated_s

# Windows behind the profile (count): pooled (kind accumulated), 1 (kind window), 0
# for ground truth.
uint32 accumulated_windows

# Start of the current driver's stint (same clock as header.stamp): kind accumulated:
# the start of the estimator's first window (since it started, or the source
# restarted), or after a detected driver change the estimated change time (the end of
# the last window consistent with the previous driver); kind window: its window_start
# (a window knows no stint); ground truth: the time from which the driver drives.
builtin_interfaces/Time stint_start

# The driver-change test of the window of this hop against the pool of the current
# driver before it (kind window: this window; kind accumulated: the newest window):
# change_statistic is chi-square distributed with change_dof degrees of freedom
# (dimensionless) for an unchanged driver; a window exceeds when change_statistic >
# change_threshold (its 1 - change_alpha quantile; change_alpha is the estimator's
# parameter). NaN and 0 when not tested (no accumulation, the pool's first window, a
# window determining nothing the pool has, ground truth).
float64 change_statistic
float64 change_threshold
uint32 change_dof

# True when a driver change was detected: kind window: at this window (change_consecutive
# windows in a row were inconsistent with the pool: their test exceeded, or the pooled
# driver did not explain them); kind accumulated: since the previous accumulated
# profile, so this is the first profile of the new driver's stint (the pool restarted
# from the new driver's data; stint_start moved). False without accumulation and for
# ground truth.
bool driver_change
