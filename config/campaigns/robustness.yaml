# Robustness campaign (issue 23 item 4) on the realistic plant: 50 kites, winds, lags, noises
# and paths sampled reproducibly from the campaign seed, each with its own best-tuned K_GL
# (L0 swept per case), the shipped MPC on top of it at that L0. The controllers keep the
# profile's models (EKF and OCP roll lag 0.25 s, the kite's mass and area they are told),
# so the sampled roll lag and noise are model mismatch.
#   evaluate campaign $(ros2 pkg prefix kite_mpc)/share/kite_mpc/config/campaigns/robustness.yaml \
#       --out results/robustness [--scheduler tcp://HOST:8786]
#   evaluate report results/robustness
# 50 cases x 3 seeds x (5 L0 + 1 MPC) = 900 runs of 40 s (about 45 min on 2 local cores).
# Names are ROS parameters (docs/parameters.md); [min, max] is uniform, [min, max, log]
# log-uniform; 'set:' fixes a value in every case.
name: robustness
config: realistic_kite.yaml         # [-] base file over the shipped kite_mpc.yaml
scenarios: [eight_realistic]
controllers: [guidance, mpc_strict]
l0_sweep: [6.0, 9.0, 12.0, 16.0, 20.0]   # [m] K_GL's look-ahead, best per case
seeds: 3                            # [-] seeds 1..3 of gusts and noise
settle: 5.0                         # [s] steady state from capture + settle
mode: deterministic                 # [-] solver iteration cap, no deadline: same on any host
cases: 50
seed: 2026                          # [-] campaign seed of the sampling
parameters:
  kite.mass: [5.0, 50.0]                  # [kg]
  kite.wing_area: [5.0, 40.0, log]        # [m^2]
  plant.wind_speed: [6.0, 16.0]           # [m/s]
  plant.roll_time_constant: [0.1, 0.5]    # [s] the kite's roll lag (the models keep 0.25)
  plant.position_noise: [0.05, 0.6, log]  # [m] per axis
  path.width: [0.70, 1.22]                # [rad] 40-70 deg of azimuth
  path.height: [0.14, 0.31]               # [rad] 8-18 deg of elevation
  path.center_elevation: [0.35, 0.61]     # [rad] 20-35 deg
