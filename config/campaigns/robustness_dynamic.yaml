# Robustness campaign of issue 23 item 4 on the dynamic plant (plant.fidelity: dynamic,
# scenario eight_dynamic; branch dynamic-plant): robustness.yaml plus the actuator's dead
# time. Until that plant is in the package, `evaluate campaign` refuses this file with
# exit code 2 naming the scenario or parameter it does not know.
#   evaluate campaign .../config/campaigns/robustness_dynamic.yaml --out results/robustness_dynamic
name: robustness_dynamic
config: realistic_kite.yaml
scenarios: [eight_dynamic]
controllers: [guidance, mpc_strict]
l0_sweep: [6.0, 9.0, 12.0, 16.0, 20.0]   # [m]
seeds: 3
settle: 5.0                         # [s]
mode: deterministic
cases: 50
seed: 2026
parameters:
  kite.mass: [5.0, 50.0]                  # [kg]
  kite.wing_area: [5.0, 40.0, log]        # [m^2]
  plant.wind_speed: [6.0, 16.0]           # [m/s]
  plant.roll_time_constant: [0.1, 0.5]    # [s]
  plant.actuator_dead_time: [0.0, 0.1]    # [s]
  plant.position_noise: [0.05, 0.6, log]  # [m]
  path.width: [0.70, 1.22]                # [rad]
  path.height: [0.14, 0.31]               # [rad]
  path.center_elevation: [0.35, 0.61]     # [rad]
