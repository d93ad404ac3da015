# PX4 SITL with SIH, identified from one `companion steptest --axis both` flight: a starting point for
# `model:` when flying the real PX4 SIH in ../shared/autopilots (not a real airframe).
#
# Vehicle: PX4 release/1.18 branch head, commit 83c4f4e5 (2026-08-08; reports v0.0.0), SIH
# quadrotor, airframe 10040_sihsim_quadx, the launcher's tuned default (EKF2 noise, MPC_XY_P 1.5,
# MPC_XY_VEL_P_ACC 3.0, MPC_XY_VEL_I_ACC 1.5; not --stock), default home, real time.
# Produced on 2026-12-15 (UTC), every process of the run inside one network namespace
# (`unshare -n sh -c 'ip link set lo up; ...'`), SITL_WORKDIR a temporary directory:
#   px4-sih 5 --clean                                      # sysid 6, companion link to UDP 127.0.0.1:14545
#   companion steptest --sysid 6 --axis both --tlog px4-step.tlog --config STEPTEST.yaml
#                                                          # 1 m steps, 3 s hold, 15 s after each (the defaults)
#   companion identify px4-step.tlog -o configs/sitl/px4-sih-model.yaml
#   with STEPTEST.yaml (a minimal daemon config; model/control only because a config must name them,
#   a step test uses neither):
#     vehicle: {url: "udpin:127.0.0.1:{offboard_port}", altitude_m: 2.0}
#     model: configs/qball.yaml
#     control: configs/control.yaml
# Position-only setpoints (type_mask 0x0DF8), LOCAL_POSITION_NED at the 50 Hz asked for (stamped
# 16/24 ms apart). SIH's hover wanders by up to 0.1 m (north) and 0.25 m (east) around the setpoint,
# a fifth of the step, which is what the fit cannot explain.
# Result: delay-free fit 89.0 % (north), 74.1 % (east); loop delay 0.22 s (north, +1.5 fit points:
# matters) and 0.16 s (east, +0.15 points: negligible, threshold 1 point). A second run of the same
# commands gave north a1 2.066, a0 3.019, b 3.064 (fit 88.7 %, delay 0.24 s, +1.7 points) and
# east a1 1.843, a0 2.358, b 2.366 (fit 75.1 %, delay 0.42 s, +1.8 points): the delay-free
# parameters repeat within 13 % (north a1) and 6 % (the rest); east's delay does not repeat: on
# that axis the wander hides it.
#
# Identified by `companion identify px4-step.tlog` on 2026-12-15 13:21 UTC.
# xddot = -a1*xdot - a0*x + b*Xd per axis (see configs/qball.yaml), fitted with no delay: the controller models none.
# Loop delay: the best tau in 0..0.5 s (at the sample period) of xddot = -a1*xdot - a0*x + b*Xd(t - tau);
# it matters when it raises the fit, 100*(1 - |residual|/|x - mean(x)|), by more than 1 percentage point.
# north: a1 1.8356, a0 3.2052, b 3.2621: fit 89.0 % (rms residual 0.0473 m, 899 samples at 0.0200 s);
#   loop delay 0.220 s (11 samples): fit 89.0 % without it, 90.5 % with it (+1.49 points: matters, threshold 1); fitted with it a1 = 2.3246, a0 = 5.1773, b = 5.2880.
# east: a1 1.8649, a0 2.3685, b 2.4270: fit 74.1 % (rms residual 0.1149 m, 917 samples at 0.0200 s);
#   loop delay 0.160 s (8 samples): fit 74.1 % without it, 74.3 % with it (+0.15 points: negligible, threshold 1); fitted with it a1 = 2.0509, a0 = 3.1234, b = 3.2018.
model:
  north:
    a1_per_s: 1.8356481326248688
    a0_per_s2: 3.2051974619224617
    b_per_s2: 3.262138549689734
  east:
    a1_per_s: 1.8649196325079507
    a0_per_s2: 2.3684758615493817
    b_per_s2: 2.42704029866715
