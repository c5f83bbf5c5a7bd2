# Learning campaign (issue 38's targets) on the dynamic plant: 50 kites sampled from the
# campaign seed (mass, area, wind, actuator dead time and rate limit, noise), each against
# its own best-tuned K_GL (L0 swept per case), the shipped `auto` with learning on from
# scratch on top of it at that L0. The controllers keep the shipped models (the MPC's
# dead time 0.05 s, no rate limit but the shipped one): the sampled actuator is mismatch.
#   evaluate campaign $(ros2 pkg prefix kite_mpc)/share/kite_mpc/config/campaigns/learning_dynamic.yaml \
#       --out results/learning_dynamic [--scheduler tcp://HOST:8786]
#   evaluate report results/learning_dynamic
# 50 cases x 1 seed x (3 L0 + 1 MPC) = 200 runs of 160 s; steady from capture + 35 s
# (about lap 3 of the 435 m eight).
name: learning_dynamic
scenarios: [eight_dynamic]
controllers: [guidance, mpc_strict]
l0_sweep: [10.0, 12.0, 15.0]        # [m] K_GL's look-ahead, best per case
seeds: 1                            # [-] seed 1 of gusts, bias and noise
duration: 160.0                     # [s] of every run
settle: 35.0                        # [s] steady state from capture + settle
mode: deterministic                 # [-] solver iteration cap, no deadline: same on any host
cases: 50
seed: 2038                          # [-] campaign seed of the sampling
parameters:
  kite.mass: [12.0, 40.0]                   # [kg]
  kite.wing_area: [10.0, 30.0, log]         # [m^2]
  plant.wind_speed: [7.0, 14.0]             # [m/s]
  plant.actuator_dead_time: [0.02, 0.1]     # [s]
  plant.actuator_rate_limit: [0.5, 1.0]     # [rad/s]
  plant.position_noise: [0.1, 0.5, log]     # [m] per axis
set:
  learning.enabled: true
