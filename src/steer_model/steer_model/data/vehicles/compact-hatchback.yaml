# A small front-engined hatchback: lighter than the thesis's car, shorter
# wheelbase, CG towards the front axle (understeer), a lighter and slightly
# slower steering.  Representative values of the class (not one model).
# SI units; cornering stiffness per tyre.
name: compact-hatchback
description: a small front-engined hatchback, understeering, 2.6 m wheelbase
m: 1250.0
C_alpha_f: 38000.0
C_alpha_r: 42000.0
I_z: 1850.0
l_f: 1.02
l_r: 1.58
J_w: 0.12
K_w: 3.5
B_w: 0.7
S_r: 16.0
l_p: 5.0
D_far: 20.0
T_N: 0.1
default_speed: 20.0
