# The simulated realistic kite (wind-window speed, gusts, 0.25 s roll lag, 0.3 m noise)
# and what flies it best: a partial parameter file, loaded after config/kite_mpc.yaml
# (which every kite_mpc executable loads first), so it sets only what differs:
#   ros2 run kite_mpc controller --ros-args --params-file <share>/config/realistic_kite.yaml
#   ros2 launch kite_mpc kite_mpc.launch.py params_file:=<share>/config/realistic_kite.yaml
#   evaluate --config <share>/config/realistic_kite.yaml ...  (its realistic scenarios)
# For a real kite, start from here with its own roll lag, noise and best L0.
/**:
  ros__parameters:
    guidance:
      lookahead: 12.0               # [m] L0: the best-tuned K_GL on this kite (evaluate --l0-sweep)
    estimator:
      enabled: true                 # [-] the EKF before guidance and MPC (both laws)
      roll_time_constant: 0.25      # [s] the kite's roll lag in the filter model
    plant:
      fidelity: realistic           # [-] the simulated kite (ignored by evaluate: per scenario)
      roll_time_constant: 0.25      # [s] its roll actuator lag
    mpc:
      roll_lag: 0.25                # [s] the same lag in the OCP (initial roll from the EKF)
      dead_time: 0.0                # [s] this simulated kite acts on a command at once
      rate_limit: false             # [-] and its roll command has no rate limit
