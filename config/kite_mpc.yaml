# kite_mpc default parameters: the single source of defaults for every node.
# Loaded first by every kite_mpc executable (plant, guidance, mpc, controller) from
# share/kite_mpc/config; a --params-file or -p given on the command line overrides it.
# Each node declares only the parameters it uses (ros2 param describe <node> <name>
# prints the meaning, unit and range). Units in [brackets]; angles in radians;
# floats must be written with a decimal point.
/**:
  ros__parameters:
    kite:
      mass: 22.8                    # [kg] kite + bridle (kitepower V3-like wing)
      wing_area: 19.75              # [m^2] projected wing area
      lift_coefficient: 0.59        # [-] C_L
      air_density: 1.225            # [kg/m^3] ISA sea level
      psi_max: 0.2617993877991494   # [rad] largest roll command (15 deg)
      roll_rate_max: 1.0            # [rad/s] steering actuator's rate limit (57 deg/s)
      tether_length: 200.0          # [m] radius of the sphere the kite flies on
    path:
      shape: lemniscate             # [-] lemniscate | ellipse | great_circle | csv
      center_azimuth: 0.0           # [rad] downwind
      center_elevation: 0.4537856055185257  # [rad] 26 deg
      width: 1.0471975511965976     # [rad] 60 deg of azimuth (full extent)
      height: 0.20943951023931956   # [rad] 12 deg of elevation (full extent)
      clockwise: true               # [-] sense of travel seen from the ground station
      csv_file: ''                  # [-] (phi, beta) table when shape is csv
      samples: 1024                 # [-] knots of the arc-length table
    guidance:
      lookahead: 20.0               # [m] L0
      reacquire_distance: 10.0      # [m] search the whole path again beyond this |d|
      min_speed: 1.0                # [m/s] no guidance output below this speed
      reset_gap: 0.5                # [s] a longer gap between states resets the tracker
      saturation: published         # [-] K_GL in S2/S3: published (+-psi_max, eq. 7) | continuous
      command_delay: 0.0            # [s] delay compensation: predict the state this far (0: off)
    estimator:
      enabled: false                # [-] estimate the state from the noisy measurement
      position_noise: 0.3           # [m] std of the position measurement per axis
      velocity_noise: 0.3           # [m/s] std of the velocity measurement per axis
      heading_noise: 0.02           # [rad/sqrt(s)] random walk of the heading
      speed_noise: 3.0              # [m/s/sqrt(s)] random walk of the speed
      roll_noise: 0.01              # [rad/sqrt(s)] random walk of the actual roll
      roll_time_constant: 0.25      # [s] roll lag in the filter model (0: roll = command)
      substeps: 2                   # [-] RK4 steps per prediction
      gravity: 0.0                  # [m/s^2] g of gravity's turn rate in the filter (0: none)
      dead_time: 0.0                # [s] actuator dead time in the filter model
      bias_noise: 0.0               # [m/s^2/sqrt(s)] random walk of the lateral accel bias (0: none)
      bias_initial_std: 2.0         # [m/s^2] std of that bias at the start
    plant:
      fidelity: paper               # [-] paper (constant speed) | realistic (wind window) | dynamic (forces)
      speed: 25.0                   # [m/s] constant speed (paper)
      wind_speed: 10.0              # [m/s] mean wind v_w (realistic)
      glide_ratio: 5.0              # [-] E = L/D of kite + tether (realistic)
      reel_out_factor: 0.3333333333333333  # [-] f = reel-out / wind speed (Loyd 1980)
      min_speed: 8.0                # [m/s] speed floor (realistic)
      roll_time_constant: 0.25      # [s] roll actuator lag (realistic)
      gust_intensity: 0.1           # [-] std of v_w / mean - 1 (realistic)
      gust_time_constant: 4.0       # [s] gust correlation time (realistic)
      position_noise: 0.3           # [m] measurement noise std per axis (realistic)
      velocity_noise: 0.3           # [m/s] measurement noise std per axis (realistic)
      seed: 0                       # [-] random seed of gusts and noise
      step_size: 0.01               # [s] largest RK4 step
      min_elevation: 0.0            # [rad] lower clamp of beta (ground)
      max_elevation: 1.5533430342749532  # [rad] upper clamp of beta (89 deg)
      initial_azimuth: 0.0          # [rad] start position
      initial_elevation: 0.4537856055185257  # [rad] start position (26 deg)
      initial_heading: 1.1519173063162575  # [rad] start heading chi (66 deg from north)
      wait_for_command: true        # [-] frozen at the initial state until the first roll_cmd
      publish_rate: 40.0            # [Hz] kite_state rate (plant timer; a multiple of 1/delta)
      real_time_factor: 1.0         # [-] use_sim_time only: sim seconds per wall second
      clock_step: 0.01              # [s] use_sim_time only: sim time between /clock messages
      drag_coefficient: 0.1         # [-] C_D of the wing alone (dynamic; L/D 5.9, van der Vlugt 2019)
      tether_diameter: 0.01         # [m] d_t (dynamic; kitepower V3 tether)
      tether_density: 724.0         # [kg/m^3] rho_t (dynamic; Dyneema, Fechner 2015)
      tether_drag_coefficient: 1.0  # [-] C_D,t (dynamic; cylinder, lumped d_t r / 4)
      gravity: 9.81                 # [m/s^2] g (dynamic)
      shear_exponent: 0.14          # [-] alpha of the power-law shear (dynamic; 1/7 law)
      shear_reference_height: 100.0  # [m] h_ref of wind_speed (dynamic)
      actuator_dead_time: 0.05      # [s] command to actuator dead time (dynamic)
      actuator_rate_limit: 0.7      # [rad/s] largest rate of the actual roll (dynamic; 40 deg/s)
      position_bias: 0.5            # [m] std of the wandering position bias (dynamic)
      position_bias_time_constant: 60.0  # [s] correlation time of that bias (dynamic)
    mpc:
      mode: auto                    # [-] guidance | mpc | auto (MPC under the model monitor)
      horizon: 2.0                  # [s] T
      intervals: 20                 # [-] N
      rk4_substeps: 1               # [-] RK4 steps per interval
      solver: fatrop                # [-] fatrop | ipopt | sqpmethod
      cost: strict_lyapunov         # [-] lyapunov | quadratic | strict_lyapunov
      cost_epsilon: 0.75            # [-] eps of V_eps (strict_lyapunov), in [0, 1]
      cost_control_weight: 0.03     # [-] w of (v^3 / L0) w (u / abar)^2 added to L_eps
      max_iterations: 50            # [-] solver iteration limit
      iteration_mode: converged     # [-] converged | rti (rti_iterations per tick, iterate used)
      rti_iterations: 1             # [-] solver iterations per tick in rti mode
      roll_lag: 0.0                 # [s] roll lag of the OCP model (0: none, the paper's)
      roll_rate_weight: 0.0         # [-] roll-rate cost weight (roll_lag > 0)
      speed_model: held             # [-] held | wind_window (speed along the horizon)
      reel_out_factor: 0.3333333333333333  # [-] f of the wind_window speed model
      command_rate_weight: 0.0      # [-] command-rate cost weight (step to the last command)
      tolerance: 0.001              # [-] solver tolerance (scaled NLP)
      barrier_init: 0.001           # [-] initial barrier parameter (fatrop, ipopt)
      smoothing: 0.05               # [-] half-width of the C1 corners in the solver
      terminal_margin: 0.0          # [-] tightening of x(T) in S1 in the solver
      terminal_tolerance: 0.001     # [rad] accept |eta(T)| <= eta_bar(T) + this
      bound_tolerance: 0.05         # [-] accept |a_s + u| <= (1 + this) abar
      jit: true                     # [-] compile the NLP to C (cached; ~3 s on first start)
      jit_compiler: gcc             # [-] C compiler for jit
      jit_flags: -O1                # [-] compiler flags for jit
      cache_dir: ''                 # [-] compiled-code cache ('' = ~/.cache/kite_mpc)
      solver_wall_time: 0.05        # [s] Ipopt max_wall_time
      acceptance_reserve: 0.0002    # [s] budget kept back for the acceptance check
      spin_wait: 0.002              # [s] poll for the solver's answer this long, then block
      native_handoff: true          # [-] solve in a worker thread that never leaves C (compiled once)
      wake_ahead: true              # [-] native worker awake around the next periodic step
      generated_solver: true        # [-] fatrop + jit: the whole solver compiled from generated C
      weight_distance: 1.0          # [1/s] quadratic cost: (d / L0)^2
      weight_heading: 1.0           # [1/s] quadratic cost: (2 sin(eta2 / 2))^2
      weight_control: 0.1           # [1/s] quadratic cost: (u / abar)^2
      terminal_weight_distance: 1.0  # [-] quadratic terminal cost: (d / L0)^2
      terminal_weight_heading: 1.0   # [-] quadratic terminal cost: (2 sin(eta2 / 2))^2
      dead_time: 0.05               # [s] actuator dead time in the OCP (x0 through the sent commands)
      rate_limit: true              # [-] kite.roll_rate_max in the OCP (held commands, bounded steps)
      gravity: 0.0                  # [m/s^2] g of gravity's turn rate in the OCP (0: none)
      disturbance: false            # [-] the estimator's lateral accel bias in the OCP (offset-free)
      sample_period: 0.05           # [s] delta: one roll_cmd per period
      solve_budget: 0.02            # [s] step time per tick (< sample_period)
      publish_at_deadline: false    # [-] publish at tick + solve_budget (constant delay)
      trigger: locked               # [-] timer | locked (phase after the guidance) | guidance (tick on it)
      trigger_window: 0.03          # [s] trigger guidance: wait this long for guidance per period
      lock_margin: 0.002            # [s] trigger locked: tick this long after fresh guidance
      state_timeout: 0.25           # [s] guidance older than this is stale
      compensate_age: false         # [-] x0 through the state's age (tick - stamp; synced clocks)
      link_delay: 0.0               # [s] expected command delay to the kite (x0 and roll_plan lead)
      curvature_ahead: false        # [-] the path's curvature along the horizon (not held at Q)
      stale_hold: 0.5               # [s] then hold K_GL this long, then loiter
      stale_roll: 0.1308996938995747  # [rad] loiter roll (7.5 deg; 0 = wings level)
      monitor_lead: 1.0             # [s] model monitor: prediction checked this far ahead
      monitor_window: 6.0           # [s] model monitor: RMS error over this long
      monitor_bound: 0.3            # [-] model monitor: trip above this (auto: K_GL goes out)
      monitor_clear: 0.5            # [-] model monitor: return below this x monitor_bound
      monitor_ratio: 1.5            # [-] model monitor: trip above this x its error for K_GL
      monitor_hold: 20.0            # [s] model monitor: handed over at least this long
      monitor_tracking: 1.05        # [-] model monitor: trip when the MPC tracks worse than this x K_GL
      monitor_tracking_window: 20.0  # [s] model monitor: tracking RMS of each law over this long (no path position)
      monitor_stretches: 20         # [-] model monitor: bins of the path position the laws' tracking is compared on
      monitor_burst: 0.2            # [-] model monitor: share of those bins a burst may cover (not a loss)
    # the lap-indexed residual learner (docs/learning.md)
    learning:
      enabled: false                # [-] learn r(s / L) and v(s / L), compose them into the MPC
      basis: hat                    # [-] hat | fourier (periodic in s / L)
      size: 20                      # [-] basis functions (hat: path segments)
      window: 0.5                   # [s] one equation per tick over this long
      memory: 90.0                  # [s] forgetting time constant
      ridge: 0.5                    # [-] eps of (R + eps I)
      min_samples: 10.0             # [-] samples per segment before it acts
      max_fraction: 0.5             # [-] correction clipped to this x abar
      min_correction: 0.05          # [-] acts only if its RMS is at least this x abar
      gate: 4.0                     # [-] refuse innovations beyond this x their RMS
      confidence: 1.5               # [-] off while recent innovations exceed this x their RMS
      confidence_time: 3.0          # [s] time constant of the recent innovations
      eta2_max: 0.6                 # [rad] learn only while |eta2| is below this
      min_speed: 3.0                # [m/s] learn only above this speed
      speed: true                   # [-] the learned speed along the horizon
      file: ''                      # [-] profile loaded at start, saved ('' = none)
      save_period: 60.0             # [s] save this often (0: at shutdown only)
    record_file: ''                 # [-] per-tick CSV written by the mpc node ('' = off)
    autostart: true                 # [-] mpc node: configure + activate itself (simulation)
    input:
      max_future_stamp: 0.05        # [s] reject messages stamped further in the future
    diagnostics:
      period: 1.0                   # [s] /diagnostics period
    visual:
      path_points: 400              # [-] poses in reference_path
      trail_length: 120             # [-] poses kept in kite_trail
      trail_period: 0.5             # [s] kite_trail period
    external_kite: false            # [-] controller: no simulated plant
    run_duration: 0.0               # [s] controller: exit after this time, 0 = never
    status_period: 5.0              # [s] controller: status line period
    executor: events                # [-] controller: events | single_threaded
    # a pilot's roll_cmd_manual, and the safety envelope; priority: envelope > manual > mpc.mode
    manual:
      enabled: true                 # [-] false: roll_cmd_manual is ignored (counted)
      timeout: 0.3                  # [s] a manual command wins while younger than this
    envelope:
      enabled: true                 # [-] false: never trips
      min_elevation: 0.17453292519943295  # [rad] elevation below this trips (10 deg)
      max_window_angle: 1.0471975511965976  # [rad] angle from the wind-window centre (60 deg)
      max_distance: 150.0           # [m] |d| above this trips
      margin_angle: 0.03490658503988659  # [rad] back inside 2 deg within both angle limits
      margin_distance: 10.0         # [m] back inside this far within max_distance
      escape_azimuth: 0.0           # [rad] the escape steers to this azimuth ...
      escape_elevation: 0.4537856055185257  # [rad] ... and elevation (26 deg), then loiters
      escape_heading_band: 0.3490658503988659  # [rad] full roll beyond this heading error (20 deg)
      loiter_roll: 0.1308996938995747  # [rad] roll of the loiter at the escape point (7.5 deg)
    bag_file: ''                    # [-] MCAP bag of the package's topics ('' = off; recorder, controller)
    excitation:
      kind: steps                   # [-] excite: steps | rate | chirp, the roll offset added to K_GL
      amplitude: 0.08726646259971647  # [rad] size of the offset (5 deg)
      start: 0.0                    # [s] after the first command
      duration: 20.0                # [s] length of the manoeuvre, then K_GL alone
      dwell: 0.4                    # [s] steps: shortest hold of one level
      f_start: 0.2                  # [Hz] chirp: first frequency
      f_end: 2.0                    # [Hz] chirp: last frequency
      max_distance: 10.0            # [m] no offset while |d| is above this
      min_elevation: 0.17453292519943295  # [rad] no offset below this elevation (10 deg)
      seed: 0                       # [-] steps: seed of the level sequence
    # the link emulator (link_emulator) between a kite domain and this ground domain
    link:
      kite_domain: 1                # [-] ROS domain id of the kite side (ROS_DOMAIN_ID: ground)
      uplink_topics: kite_state     # [-] kite -> ground: name[:type[:ground name]], comma separated
      downlink_topics: roll_cmd,roll_plan  # [-] ground -> kite: name[:type[:kite name]]
      seed: 0                       # [-] seed of the random numbers of both directions
      outage_duration: 0.0          # [s] each outage (both directions; 0 = none)
      outage_period: 0.0            # [s] an outage every this long (0 = a single one)
      outage_start: 0.0             # [s] first outage after the start
      max_queue: 1000               # [-] most packets in flight per direction
      uplink:
        loss: 0.0                   # [-] mean loss rate
        loss_model: bernoulli       # [-] bernoulli | gilbert_elliott (bursts)
        burst_length: 1.0           # [-] mean burst length in packets (gilbert_elliott)
        delay: 0.0                  # [s] fixed delay
        jitter: 0.0                 # [s] extra delay, uniform in [0, jitter]
        duplicate: 0.0              # [-] probability of a second copy
        reorder: true               # [-] delays may cross (false: FIFO)
      downlink:
        loss: 0.0                   # [-] mean loss rate
        loss_model: bernoulli       # [-] bernoulli | gilbert_elliott (bursts)
        burst_length: 1.0           # [-] mean burst length in packets (gilbert_elliott)
        delay: 0.0                  # [s] fixed delay
        jitter: 0.0                 # [s] extra delay, uniform in [0, jitter]
        duplicate: 0.0              # [-] probability of a second copy
        reorder: true               # [-] delays may cross (false: FIFO)
    # the kite-side steering buffer (steering_buffer): plays roll_plan, bounded
    steering:
      rate: 40.0                    # [Hz] roll_cmd to the actuator
      max_age: 1.0                  # [s] oldest plan (by state stamp) / command (by arrival) played
      hold: 0.5                     # [s] then the last command held this long
      safe_roll: 0.1308996938995747  # [rad] then this roll in the last turn direction (7.5 deg)
