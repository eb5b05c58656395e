# The thesis's car: G. Xin (2016), Table 2-1 (I_z in kg m^2, K_w in N m/rad,
# B_w in N m s/rad: the printed units are typos, see docs/model.md).
# Neutral steer (l_f C_alpha_f = l_r C_alpha_r).  SI units; cornering
# stiffness per tyre.
name: thesis-sedan
description: the thesis's mid-size sedan (Table 2-1), neutral steer
m: 1600.0
C_alpha_f: 30000.0
C_alpha_r: 30000.0
I_z: 3136.0
l_f: 1.4
l_r: 1.4
J_w: 0.2
K_w: 4.2
B_w: 1.0
S_r: 15.0
l_p: 5.0
D_far: 20.0
T_N: 0.1
default_speed: 25.0
