# ArduCopter SITL, identified from one `companion steptest --axis both` flight: a starting point for
# `model:` when flying the real ArduCopter SITL in ../shared/autopilots (not a real airframe).
#
# Vehicle: ArduPilot master, 4.7.0-dev (commit 90700977c5), SITL's built-in `quad` physics, the
# launcher's copter.parm, fresh eeprom (--wipe), default home 47.397742,8.545594,488,0, --speedup 1
# (real time: the daemon's own latency is then vehicle time as it would be on a companion computer).
# Produced on 2026-12-15 (UTC), every process of the run inside one network namespace
# (`unshare -n sh -c 'ip link set lo up; ...'`), SITL_WORKDIR a temporary directory:
#   arducopter-sitl 5 --speedup 1 --wipe                  # sysid 6, companion link to UDP 127.0.0.1:14545
#   companion steptest --sysid 6 --axis both --tlog ardu-step.tlog --config STEPTEST.yaml
#                                                          # 1 m steps, 3 s hold, 15 s after each (the defaults)
#   companion identify ardu-step.tlog -o configs/sitl/arducopter-model.yaml
#   with STEPTEST.yaml (a minimal daemon config; model/control only because a config must name them,
#   a step test uses neither):
#     vehicle: {url: "udpin:127.0.0.1:{offboard_port}", altitude_m: 2.0}
#     model: configs/qball.yaml
#     control: configs/control.yaml
# LOCAL_POSITION_NED came 40 s after the SITL started; arming was accepted at once after that, the
# take-off took 4 s. Position-only targets (type_mask 0x0FF8): GUIDED's own path shaping is part of
# what was fitted, and most of the delay.
# Result: delay-free fit 96.5 % (north), 95.0 % (east); loop delay 0.20 s (north, +1.6 fit points)
# and 0.32 s (east, +3.8 points): both matter (threshold 1 point). A second run of the same
# commands gave the same to within 1 % (north a1 1.527, a0 1.357, b 1.381; east 1.565, 1.305,
# 1.311; fit 96.4 / 95.0 %) and the same delays, 0.20 / 0.32 s: the axes really differ.
#
# Identified by `companion identify ardu-step.tlog` on 2026-12-15 13:21 UTC.
# xddot = -a1*xdot - a0*x + b*Xd per axis (see configs/qball.yaml), fitted with no delay: the controller models none.
# Loop delay: the best tau in 0..0.5 s (at the sample period) of xddot = -a1*xdot - a0*x + b*Xd(t - tau);
# it matters when it raises the fit, 100*(1 - |residual|/|x - mean(x)|), by more than 1 percentage point.
# north: a1 1.5328, a0 1.3638, b 1.3887: fit 96.5 % (rms residual 0.0146 m, 900 samples at 0.0200 s);
#   loop delay 0.200 s (10 samples): fit 96.5 % without it, 98.1 % with it (+1.63 points: matters, threshold 1); fitted with it a1 = 1.9480, a0 = 1.9497, b = 1.9914.
# east: a1 1.5709, a0 1.3154, b 1.3211: fit 95.0 % (rms residual 0.0206 m, 914 samples at 0.0200 s);
#   loop delay 0.320 s (16 samples): fit 95.0 % without it, 98.9 % with it (+3.83 points: matters, threshold 1); fitted with it a1 = 2.3630, a0 = 2.4253, b = 2.4453.
model:
  north:
    a1_per_s: 1.5327690707916237
    a0_per_s2: 1.363839399719901
    b_per_s2: 1.388718315695223
  east:
    a1_per_s: 1.5709416259918405
    a0_per_s2: 1.315418372546908
    b_per_s2: 1.321059883086023
