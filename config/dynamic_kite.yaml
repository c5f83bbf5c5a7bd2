# The simulated dynamic kite (plant.fidelity dynamic: a point mass on the tether driven by
# forces, gravity, shear, gusts, an actuator with 0.05 s dead time, 0.25 s lag and a
# 0.7 rad/s rate limit, a biased noisy sensor) and what flies it best: a partial parameter
# file, loaded after config/kite_mpc.yaml, so it sets only what differs:
#   ros2 run kite_mpc controller --ros-args --params-file <share>/config/dynamic_kite.yaml
#   evaluate --config <share>/config/dynamic_kite.yaml --scenarios eight_dynamic ...
# For a real kite, start from here with its own actuator (dead time, rate limit) and best L0.
/**:
  ros__parameters:
    kite:
      roll_rate_max: 0.7            # [rad/s] the actuator's rate limit (plant.actuator_rate_limit)
    guidance:
      lookahead: 12.0               # [m] L0: the best-tuned K_GL on this kite (evaluate --l0-sweep)
    plant:
      fidelity: dynamic             # [-] the simulated kite (ignored by evaluate: per scenario)
    mpc:
      dead_time: 0.05               # [s] the actuator's dead time (plant.actuator_dead_time)
      rate_limit: true              # [-] kite.roll_rate_max in the OCP
