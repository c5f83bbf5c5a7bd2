# Copyright 2026 kite_mpc developers
# SPDX-License-Identifier: Apache-2.0
#
# The stranger kite (issue 40 item 4): a kite configuration the package was never tuned
# on, kept out of config/ on purpose, for the dynamic plant (plant.fidelity dynamic,
# kite_mpc/dynamic_plant.py). A partial parameter file in the layered format of
# config/dynamic_kite.yaml: loaded after config/kite_mpc.yaml, it sets only what differs,
# and the plant and the controller read the same file (as a user with a new kite would
# give both the kite's data sheet):
#   plant      --ros-args --params-file benchmarks/kites/stranger.yaml
#   controller --ros-args --params-file benchmarks/kites/stranger.yaml -p external_kite:=true
#   python benchmarks/link.py --plants stranger ...
#
# What the ground is told (kite.*, path.*, mpc.dead_time): a heavier, larger, less agile
# kite (lift / mass 0.73x the dynamic kite's at the same speed) with a slower steering
# actuator, on a longer tether and a narrower eight. What only the plant knows (plant.*,
# the truth): its roll lag, a dead time LONGER than the one on its data sheet (0.07 s
# flown, 0.06 s told), a weaker wind and its own gusts, drag, tether, sensor noise and
# bias. Nothing of the MPC was tuned on it: its weights, horizon, solver, monitor and
# the link options are the shipped defaults. Only L0 was chosen, the way
# config/dynamic_kite.yaml tells a user to (K_GL's best L0 of a clean ROS-free loop):
#   evaluate --out /tmp/sweep --config benchmarks/kites/stranger.yaml \
#       --scenarios eight_dynamic --controllers guidance --no-doa --duration 40 \
#       --budget-mode deterministic --l0-sweep 8 12 16 20
# 2026-12-25 (2-core VM): steady RMS d 3.6 m at 16 m (5.4 m at the shipped 20 m; 8 and
# 12 m do not capture on every seed). The dynamic kite: 2.25 m (K_GL at 12 m, seed 1).
#
# For identification tests (another helper's): the true values are below, with the
# shipped default each replaces; identify them from flights and compare:
#   plant.actuator_dead_time 0.07 s (default 0.05; the data sheet says 0.06),
#   plant.roll_time_constant 0.30 s (0.25), plant.actuator_rate_limit 0.6 rad/s (0.7),
#   kite.mass 40 kg (22.8), kite.wing_area 25 m^2 (19.75), kite.lift_coefficient 0.60
#   (0.59), kite.tether_length 250 m (200), plant.wind_speed 9 m/s (10),
#   plant.drag_coefficient 0.12 (0.1), plant.tether_diameter 0.006 m (0.01),
#   plant.gust_intensity 0.12 (0.1), gust_time_constant 3 s (4); the path 50 x 14 deg
#   at 28 deg elevation (60 x 12 deg at 26 deg).
/**:
  ros__parameters:
    kite:
      mass: 40.0                    # [kg] kite + bridle
      wing_area: 25.0               # [m^2] projected wing area
      lift_coefficient: 0.60        # [-] C_L
      psi_max: 0.2617993877991494   # [rad] largest roll command (15 deg, the shipped one)
      roll_rate_max: 0.6            # [rad/s] the data sheet's actuator rate limit (34 deg/s)
      tether_length: 250.0          # [m] tether length
    guidance:
      lookahead: 16.0               # [m] L0: K_GL's best on this kite (the sweep above)
    path:
      center_elevation: 0.4886921905584123  # [rad] 28 deg
      width: 0.8726646259971648     # [rad] 50 deg of azimuth
      height: 0.2443460952792061    # [rad] 14 deg of elevation
    plant:
      fidelity: dynamic             # [-] the force-driven point mass
      wind_speed: 9.0               # [m/s] mean wind at shear_reference_height
      roll_time_constant: 0.30      # [s] roll lag of the actuator (not told to the ground)
      actuator_dead_time: 0.07      # [s] true command -> actuator dead time
      actuator_rate_limit: 0.6      # [rad/s] true rate limit of the actual roll
      drag_coefficient: 0.12        # [-] C_D of the wing alone
      tether_diameter: 0.006        # [m] d_t
      gust_intensity: 0.12          # [-] std of v_w / mean - 1
      gust_time_constant: 3.0       # [s] gust correlation time
      position_noise: 0.25          # [m] sensor noise per axis
      velocity_noise: 0.35          # [m/s] sensor noise per axis
      position_bias: 0.4            # [m] std of the wandering position bias
      seed: 7                       # [-] its own gusts and noise
      initial_elevation: 0.4886921905584123  # [rad] start at the path's centre (28 deg)
    mpc:
      dead_time: 0.06               # [s] the data sheet's dead time (the true one is 0.07 s)
      rate_limit: true              # [-] kite.roll_rate_max in the OCP (a rate-limited actuator)
