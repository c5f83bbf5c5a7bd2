# Copyright 2026 kite_mpc developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
The one table of kite_mpc's ROS parameters: name, type, unit, range, meaning, run-time policy.

Data only (no rclpy; the values are in ``config/kite_mpc.yaml``), read by
:mod:`kite_mpc.nodes.parameters`, which declares, checks and converts them. Run-time
changes (``ros2 param set``) follow ``Spec.change``:

* ``start``   read-only: the value is used only at start (timer periods, initial state);
  rclpy refuses the change with "read-only".
* ``live``    applied at once (budgets, timeouts).
* ``rebuild`` the node rebuilds the core object it feeds (path, guidance law, plant, MPC
  solver) from a copy of all its values, off the MPC timer's thread, and swaps it in
  atomically only if the whole build succeeds; otherwise the change is refused with
  the build's error as the reason and the old object keeps running.
"""

from dataclasses import dataclass
import math
from typing import Dict, Iterable, Optional, Tuple

START, LIVE, REBUILD = 'start', 'live', 'rebuild'


@dataclass(frozen=True)
class Spec:
    """Declaration of one ROS parameter."""

    name: str                       # [-] dotted ROS name, e.g. 'mpc.horizon'
    kind: type                      # [-] float, int, bool or str
    unit: str                       # [-] unit shown in the description ('-' if none)
    description: str                # [-] what the value means
    low: Optional[float] = None     # [unit] inclusive lower bound (numbers)
    high: Optional[float] = None    # [unit] inclusive upper bound (numbers)
    choices: Tuple[str, ...] = ()   # [-] allowed strings (empty: any string)
    change: str = REBUILD           # [-] run-time policy: START, LIVE or REBUILD

    def text(self) -> str:
        """Return the ParameterDescriptor description: meaning, unit, run-time policy."""
        extra = {START: 'read-only after start', LIVE: 'applied at once',
                 REBUILD: 'rebuilds the affected core object, swapped in if valid'}[self.change]
        choice = f"; one of {', '.join(self.choices)}" if self.choices else ''
        return f'{self.description} [{self.unit}]{choice} ({extra})'


_DEG = math.pi / 180.0

SPECS: Tuple[Spec, ...] = (
    # -- kite (KiteParams) -----------------------------------------------------------
    Spec('kite.mass', float, 'kg', 'kite + bridle mass m', 0.5, 1000.0),
    Spec('kite.wing_area', float, 'm^2', 'projected wing area A', 0.1, 1000.0),
    Spec('kite.lift_coefficient', float, '-', 'lift coefficient C_L', 0.05, 3.0),
    Spec('kite.air_density', float, 'kg/m^3', 'air density rho', 0.3, 1.6),
    Spec('kite.psi_max', float, 'rad', 'largest roll command psi_max (eq. 1)',
         0.5 * _DEG, 80.0 * _DEG),
    Spec('kite.roll_rate_max', float, 'rad/s',
         'fastest the roll command may change: the steering actuator\'s rate limit; every '
         'command that goes out is limited to it', 0.01, 100.0),
    Spec('kite.tether_length', float, 'm', 'tether length r = radius of the sphere',
         5.0, 5000.0),
    # -- path (PathParams) -----------------------------------------------------------
    Spec('path.shape', str, '-', 'reference path shape (great_circle: for tests)',
         choices=('lemniscate', 'ellipse', 'great_circle', 'csv')),
    Spec('path.center_azimuth', float, 'rad', 'azimuth phi of the path centre',
         -math.pi / 2, math.pi / 2),
    Spec('path.center_elevation', float, 'rad', 'elevation beta of the path centre',
         0.0, 89.0 * _DEG),
    Spec('path.width', float, 'rad', 'azimuth extent of the path', 0.5 * _DEG, math.pi),
    Spec('path.height', float, 'rad', 'elevation extent of the path', 0.5 * _DEG, math.pi / 2),
    Spec('path.clockwise', bool, '-', 'direction of travel seen from the ground station'),
    Spec('path.csv_file', str, '-',
         "table of (phi, beta) points when shape is 'csv'; relative names are looked up "
         'in the working directory, then in share/kite_mpc/config'),
    Spec('path.samples', int, '-', 'points used to discretise the path', 16, 100000),
    # -- guidance law (GuidanceParams) -----------------------------------------------
    Spec('guidance.lookahead', float, 'm', 'look-ahead distance L0 (section 2.3)', 0.1, 1000.0),
    Spec('guidance.reacquire_distance', float, 'm',
         'cross-track distance beyond which the projection onto the path is searched '
         'globally again', 0.1, 100000.0),
    Spec('guidance.min_speed', float, 'm/s', 'below this speed the guidance output is invalid',
         0.0, 100.0),
    Spec('guidance.saturation', str, '-',
         'K_GL in S2/S3: published = +-psi_max (eq. 7); continuous = the S1-boundary roll '
         '2 v^2 / L1 sin(eta_bar) (eq. 11), less than psi_max where eta_bar = pi/2; the mpc '
         'node models the same law', choices=('published', 'continuous'), change=START),
    Spec('guidance.reset_gap', float, 's',
         'a gap between two kite states longer than this resets the path tracker (and '
         'restarts the state estimator from the measurement)',
         0.01, 60.0, change=LIVE),
    Spec('guidance.command_delay', float, 's',
         "delay compensation of K_GL alone: the guidance message's K_GL is the law at the "
         '(estimated) state predicted this far ahead with the newest roll_cmd held (what goes '
         'out in mode guidance, on a fallback, in the stale hold); its other fields stay the '
         "state's, from which the MPC predicts x0 over mpc.dead_time itself; set it to the "
         'state-to-command latency plus the actuator dead time, as mpc.dead_time (0: off)',
         0.0, 0.5, change=LIVE),
    # -- state estimator (EstimatorParams; guidance node and evaluation) -------------
    Spec('estimator.enabled', bool, '-', 'estimate the kite state (EKF on the sphere) from '
         'the noisy measurement in the guidance node, before guidance and MPC (both laws see '
         'the estimate; published on kite_state_estimate)'),
    Spec('estimator.position_noise', float, 'm', 'std of the position measurement per axis',
         1e-4, 100.0),
    Spec('estimator.velocity_noise', float, 'm/s', 'std of the velocity measurement per axis',
         1e-4, 100.0),
    Spec('estimator.heading_noise', float, 'rad/sqrt(s)',
         'random walk of the heading (turns the model does not explain)', 0.0, 10.0),
    Spec('estimator.speed_noise', float, 'm/(s sqrt(s))',
         'random walk of the speed (wind window, gusts)', 0.0, 100.0),
    Spec('estimator.roll_noise', float, 'rad/sqrt(s)', 'random walk of the actual roll',
         0.0, 10.0),
    Spec('estimator.roll_time_constant', float, 's',
         'first-order roll lag of the kite in the filter model (0: roll = command)', 0.0, 10.0),
    Spec('estimator.substeps', int, '-', 'RK4 steps per prediction', 1, 100),
    Spec('estimator.gravity', float, 'm/s^2', "g of gravity's turn rate g cos(beta) sin(chi) / v "
         'in the filter model (0: none; 9.80665 standard gravity); set it as mpc.gravity',
         0.0, 100.0),
    Spec('estimator.dead_time', float, 's', 'actuator dead time in the filter model: a command '
         'acts this long after it is sent (0: at once)', 0.0, 1.0),
    Spec('estimator.bias_noise', float, 'm/(s^2 sqrt(s))', 'random walk of the lateral '
         'acceleration bias state (a steady side force the model does not explain, fed to '
         "the MPC's a_dist; 0: no bias, it stays 0)", 0.0, 100.0),
    Spec('estimator.bias_initial_std', float, 'm/s^2', 'standard deviation of the bias at '
         'the filter\'s start (estimator.bias_noise > 0)', 0.0, 100.0),
    # -- plant simulator (PlantParams) -----------------------------------------------
    Spec('plant.fidelity', str, '-', "plant model: the paper's kinematics, a realistic kite "
         '(the same kinematics, wind-window speed) or dynamic (a point mass on the tether '
         'driven by forces: kite_mpc.dynamic_plant)',
         choices=('paper', 'realistic', 'dynamic')),
    Spec('plant.speed', float, 'm/s', "constant kite speed ('paper')", 0.5, 150.0),
    Spec('plant.wind_speed', float, 'm/s', "mean wind speed v_w ('realistic')", 0.1, 60.0),
    Spec('plant.glide_ratio', float, '-', "glide ratio E = L/D of kite + tether ('realistic')",
         0.5, 50.0),
    Spec('plant.reel_out_factor', float, '-', "reel-out speed / wind speed f ('realistic')",
         0.0, 0.9),
    Spec('plant.min_speed', float, 'm/s', "floor of the kite speed ('realistic')", 0.1, 100.0),
    Spec('plant.roll_time_constant', float, 's', "first-order roll lag ('realistic')",
         0.001, 10.0),
    Spec('plant.gust_intensity', float, '-', "std of the wind speed / mean - 1 ('realistic')",
         0.0, 1.0),
    Spec('plant.gust_time_constant', float, 's', "gust correlation time ('realistic')",
         0.01, 600.0),
    Spec('plant.position_noise', float, 'm', "measurement noise std per axis ('realistic')",
         0.0, 100.0),
    Spec('plant.velocity_noise', float, 'm/s', "measurement noise std per axis ('realistic')",
         0.0, 100.0),
    Spec('plant.seed', int, '-', 'random seed of gusts and noise', 0, 2 ** 31 - 1),
    Spec('plant.step_size', float, 's', 'largest fixed RK4 step of the plant', 1e-5, 0.1),
    Spec('plant.min_elevation', float, 'rad', 'lower clamp of beta (the ground)', 0.0,
         80.0 * _DEG),
    Spec('plant.max_elevation', float, 'rad', 'upper clamp of beta (below the zenith)',
         1.0 * _DEG, 89.9 * _DEG),
    Spec('plant.initial_azimuth', float, 'rad', 'azimuth phi at start', -math.pi / 2,
         math.pi / 2, change=START),
    Spec('plant.initial_elevation', float, 'rad', 'elevation beta at start', 0.0, 89.0 * _DEG,
         change=START),
    Spec('plant.initial_heading', float, 'rad',
         'heading chi at start, from local north (up) towards east (+phi)',
         -math.pi, math.pi, change=START),
    Spec('plant.wait_for_command', bool, '-',
         'hold the simulated kite at its initial state until the first roll_cmd arrives '
         '(runs start the same whatever order the processes come up in)', change=START),
    Spec('plant.publish_rate', float, 'Hz', 'rate of kite_state (plant integration timer)',
         1.0, 1000.0, change=START),
    Spec('plant.real_time_factor', float, '-',
         'with use_sim_time: simulated seconds per wall-clock second (the plant publishes '
         '/clock); ignored on wall-clock time', 0.05, 20.0, change=START),
    Spec('plant.clock_step', float, 's',
         'with use_sim_time: simulated time between two /clock messages', 1e-3, 0.1,
         change=START),
    # ('dynamic' only: kite_mpc.dynamic_plant; sources in docs/dynamic-plant.md)
    Spec('plant.drag_coefficient', float, '-', "drag coefficient C_D of the wing alone "
         "('dynamic')", 0.0, 2.0),
    Spec('plant.tether_diameter', float, 'm', "tether diameter d_t ('dynamic')", 0.0, 0.1),
    Spec('plant.tether_density', float, 'kg/m^3', "tether material density rho_t ('dynamic')",
         0.0, 3000.0),
    Spec('plant.tether_drag_coefficient', float, '-', "drag coefficient C_D,t of the tether "
         "(cylinder), lumped at the kite with area d_t r / 4 ('dynamic')", 0.0, 3.0),
    Spec('plant.gravity', float, 'm/s^2', "gravitational acceleration g ('dynamic')",
         0.0, 30.0),
    Spec('plant.shear_exponent', float, '-', "wind shear: exponent alpha of (h / h_ref)^alpha "
         "('dynamic')", 0.0, 1.0),
    Spec('plant.shear_reference_height', float, 'm', "height h_ref at which plant.wind_speed "
         "is the mean wind ('dynamic')", 1.0, 2000.0),
    Spec('plant.actuator_dead_time', float, 's', "dead time from roll command to actuator "
         "('dynamic')", 0.0, 1.0),
    Spec('plant.actuator_rate_limit', float, 'rad/s', "largest rate of the actual roll "
         "('dynamic')", 0.01, 100.0),
    Spec('plant.position_bias', float, 'm', "std of the slowly wandering position bias per "
         "axis ('dynamic')", 0.0, 100.0),
    Spec('plant.position_bias_time_constant', float, 's', "correlation time of the position "
         "bias ('dynamic')", 0.1, 1e5),
    # -- MPC (MpcParams) -------------------------------------------------------------
    Spec('mpc.horizon', float, 's', 'prediction horizon T', 0.05, 60.0),
    Spec('mpc.intervals', int, '-', 'shooting intervals N over the horizon', 1, 500),
    Spec('mpc.rk4_substeps', int, '-', 'RK4 steps per interval', 1, 50),
    Spec('mpc.solver', str, '-', 'NLP solver (sqpmethod uses qrqp)',
         choices=('fatrop', 'ipopt', 'sqpmethod')),
    Spec('mpc.cost', str, '-', 'OCP cost: lyapunov (G = V, L = -Vdot, eq. 14), quadratic, or '
         'strict_lyapunov (G = V_eps, L = -dV_eps/dt along K_GL: sees d, keeps eq. 9)',
         choices=('lyapunov', 'quadratic', 'strict_lyapunov')),
    Spec('mpc.cost_epsilon', float, '-', 'eps of the strict Lyapunov function V_eps (cross '
         'term eps rho sin(eta2) / sqrt(1 + rho^2), rho = d / L0); mpc.cost strict_lyapunov',
         0.0, 1.0),
    Spec('mpc.cost_control_weight', float, '-', 'w of the effort term (v^3 / L0) w (u / abar)^2 '
         'added to L_eps (mpc.cost strict_lyapunov): trades tracking for roll activity; zero '
         'under K_GL, so the decrease condition (9) is kept', 0.0, 1e3),
    Spec('mpc.max_iterations', int, '-', 'solver iteration limit', 1, 10000),
    Spec('mpc.iteration_mode', str, '-', 'converged: solve to mpc.tolerance (at most '
         'mpc.max_iterations); rti: real-time iteration, at most mpc.rti_iterations per tick '
         'from the shifted previous solution, the iterate sent if it passes the exact checks '
         '(a)-(d) whether converged or not', choices=('converged', 'rti')),
    Spec('mpc.rti_iterations', int, '-', 'solver iterations per tick with mpc.iteration_mode '
         'rti', 1, 100),
    Spec('mpc.roll_lag', float, 's', "first-order roll lag of the OCP's model: the kite turns "
         'with its actual lateral acceleration, a third state that follows the command with '
         'this time constant, starting from the roll the sent commands give (0: the paper\'s '
         'model, roll = command at once; the certificate (9) holds for that model only)',
         0.0, 5.0),
    Spec('mpc.roll_rate_weight', float, '-', 'w_r of the roll-rate cost (v^3 / L0) w_r ((command '
         '- a) / abar)^2 added to L when mpc.roll_lag > 0 (zero when the roll has caught up)',
         0.0, 1e3),
    Spec('mpc.speed_model', str, '-', 'the speed along the horizon: held (the measured '
         'speed) or wind_window (Loyd: the measured speed times the ratio of cos(beta) '
         'cos(phi) - f where the path takes the kite to the same at Q; kite_mpc.speed_profile)',
         choices=('held', 'wind_window')),
    Spec('mpc.reel_out_factor', float, '-', 'f (reel-out speed / wind speed) of '
         'mpc.speed_model wind_window', 0.0, 0.95),
    Spec('mpc.command_rate_weight', float, '-', 'w_c of the command-rate cost (v^3 / L0) h w_c '
         '(step / abar)^2 of each interval, step its command minus the one before (the first: '
         'minus the last command sent); 0: none. Nonzero under K_GL, so the certificate (9) '
         'holds only approximately', 0.0, 1e3),
    Spec('mpc.tolerance', float, '-', 'solver tolerance (scaled NLP)', 1e-12, 1.0),
    Spec('mpc.barrier_init', float, '-', 'initial barrier parameter (fatrop, ipopt)',
         1e-12, 10.0),
    Spec('mpc.smoothing', float, '-', 'half-width of the C1 corners of the saturations in the '
         'solver (notes §1.9)', 1e-4, 0.99),
    Spec('mpc.terminal_margin', float, '-', 'tightening of x(T) in S1 inside the solver',
         0.0, 0.49),
    Spec('mpc.terminal_tolerance', float, 'rad', 'accept |eta(T)| <= eta_bar(T) + this',
         0.0, 1.0),
    Spec('mpc.bound_tolerance', float, '-', 'accept |a_s + u| <= (1 + this) abar per node',
         0.0, 1.0),
    Spec('mpc.jit', bool, '-', 'compile the NLP to C (cached on disk)'),
    Spec('mpc.jit_compiler', str, '-', 'C compiler for mpc.jit'),
    Spec('mpc.jit_flags', str, '-', 'compiler flags for mpc.jit, space separated'),
    Spec('mpc.cache_dir', str, '-', "compiled-code cache ('' = ~/.cache/kite_mpc)"),
    Spec('mpc.solver_wall_time', float, 's', 'Ipopt max_wall_time (other solvers: '
         'mpc.max_iterations)', 1e-4, 60.0),
    Spec('mpc.acceptance_reserve', float, 's', 'part of the budget kept for the acceptance '
         'check', 0.0, 1.0),
    Spec('mpc.spin_wait', float, 's', "poll for the solver's answer this long (yielding the "
         'CPU), then block until the budget ends: a blocked thread can take 0.1-1 ms to wake; '
         'also how long an armed native worker waits spinning for its job', 0.0, 1.0),
    Spec('mpc.native_handoff', bool, '-', 'solve in a worker thread that never leaves C '
         '(compiled once with mpc.jit_compiler, cached): armed at the start of a step, it '
         'takes the solve without waking up or taking the GIL; false: a Python thread'),
    Spec('mpc.wake_ahead', bool, '-', 'with mpc.native_handoff: the worker also wakes by '
         'itself half of mpc.spin_wait before the next periodic step is due and spins until half '
         'of it after, so that the step finds it awake (no futex wake); false: it sleeps until '
         'the step arms it'),
    Spec('mpc.generated_solver', bool, '-', 'with mpc.solver fatrop and mpc.jit: compile the '
         "whole solver from CasADi's generated C code (Fatrop called from C, cached) instead "
         "of CasADi's Fatrop plugin calling the compiled NLP functions; no effect otherwise"),
    Spec('mpc.weight_distance', float, '1/s', 'quadratic cost weight of (d / L0)^2', 0.0, 1e6),
    Spec('mpc.weight_heading', float, '1/s', 'quadratic cost weight of (2 sin(eta2 / 2))^2',
         0.0, 1e6),
    Spec('mpc.weight_control', float, '1/s', 'quadratic cost weight of (u / abar)^2', 0.0, 1e6),
    Spec('mpc.terminal_weight_distance', float, '-', 'quadratic terminal weight of (d / L0)^2',
         0.0, 1e6),
    Spec('mpc.terminal_weight_heading', float, '-',
         'quadratic terminal weight of (2 sin(eta2 / 2))^2', 0.0, 1e6),
    Spec('mpc.dead_time', float, 's', "actuator dead time in the OCP's model: x0 is the "
         'measured state propagated through it with the commands already sent (an input '
         'buffer), the first decision acts after it; without mpc.compensate_age counted '
         "from the state's stamp: the state-to-command latency plus the actuator's dead "
         'time, as identify writes it (0: none)', 0.0, 0.99),
    Spec('mpc.rate_limit', bool, '-', "kite.roll_rate_max in the OCP's model: each "
         "interval's command held and its step from the one before bounded (solver: a "
         'constraint, exact rollout: a clip)'),
    Spec('mpc.gravity', float, 'm/s^2', "g of gravity's lateral acceleration g cos(beta) "
         "sin(chi) in the OCP's model, chi and beta from the path ahead (0: none; 9.80665 "
         'standard gravity)', 0.0, 100.0),
    Spec('mpc.disturbance', bool, '-', "the estimator's lateral acceleration bias "
         "(estimator.bias_noise) in the OCP's model (offset-free MPC)"),
    Spec('mpc.sample_period', float, 's', 'MPC period delta: one roll_cmd per period',
         0.005, 10.0, change=START),
    Spec('mpc.mode', str, '-',
         'which law commands: guidance (K_GL every tick), mpc (the MPC whenever it is '
         'accepted) or auto (the MPC under the model-mismatch monitor)',
         choices=('guidance', 'mpc', 'auto'), change=LIVE),
    Spec('mpc.solve_budget', float, 's',
         'time allowed to the solver per tick (must be < mpc.sample_period); a later '
         'answer is discarded and the guidance command goes out', 1e-6, 10.0, change=LIVE),
    Spec('mpc.publish_at_deadline', bool, '-',
         'publish every command at tick + mpc.solve_budget (constant delay and phase) '
         'instead of as soon as the step returns', change=LIVE),
    Spec('mpc.trigger', str, '-',
         'what starts a tick: timer (every sample_period), locked (the timer with its phase '
         'locked mpc.lock_margin after the arrival of fresh guidance, when the rates are '
         'commensurate; intervals stay regular) or guidance (the first fresh '
         'guidance after each timer period, the timer then only a watchdog that sends '
         'when none came: lowest latency, interval jitter up to the guidance period)',
         choices=('timer', 'locked', 'guidance'), change=START),
    Spec('mpc.lock_margin', float, 's',
         'trigger locked: the ticks come this long after the typical arrival of fresh '
         'guidance (its spread must fit; must be < mpc.sample_period)', 0.0, 10.0,
         change=START),
    Spec('mpc.trigger_window', float, 's',
         'trigger guidance: the tick waits this long into each period for fresh guidance, '
         'then the watchdog ticks with the newest (must be < mpc.sample_period)', 0.001, 10.0,
         change=START),
    Spec('mpc.state_timeout', float, 's',
         'newest guidance older than this (by its state stamp) is stale', 0.001, 60.0,
         change=LIVE),
    Spec('mpc.compensate_age', bool, '-',
         'predict from the state\'s measured age when the states come over a link (the '
         'median age at the tick above 10 ms; below, the ground\'s own pipeline, in '
         'mpc.dead_time): x0 is propagated over tick time - its stamp with the commands '
         'sent, then over mpc.dead_time, and the path\'s curvature is taken there; needs '
         'the kite\'s and the ground\'s clocks synchronised (a median age outside [0, 1] s '
         'is not used); false: never', change=LIVE),
    Spec('mpc.link_delay', float, 's',
         'delay of roll_cmd / roll_plan to the kite (a radio link): x0 is propagated over '
         'it too (as a longer dead time), the path\'s curvature taken there, and roll_plan '
         'starts this much after the tick; -1: measured, the median of the kite side\'s '
         'roll_plan_ack (steering_buffer), 0 when none is heard or below 10 ms; >= 0: this '
         'value (an override)', -1.0, 1.0, change=LIVE),
    Spec('mpc.curvature_ahead', bool, '-',
         'predict with the path\'s curvature where the kite will be at each shooting '
         'interval (from Q at the predicted speed) instead of the curvature at Q held: the '
         'plan (roll_plan) stays good over a link outage', change=LIVE),
    Spec('mpc.stale_hold', float, 's',
         'when stale: hold the last guidance roll K_GL this long, then loiter', 0.0, 60.0,
         change=LIVE),
    Spec('mpc.stale_roll', float, 'rad',
         'when stale after the hold: constant roll of this size in the last turn direction '
         '(a loiter circle; 0 = wings level); at most kite.psi_max', 0.0, 80.0 * _DEG,
         change=LIVE),
    Spec('mpc.monitor_lead', float, 's',
         'model-mismatch monitor: the predicted (d, eta2) of what went out is compared with '
         'the measured state this far ahead (a longer lead is mpc.horizon; kite_mpc.monitor)',
         0.05, 60.0, change=LIVE),
    Spec('mpc.monitor_window', float, 's',
         'model-mismatch monitor: its mismatch is the RMS of the error '
         'sqrt((dd / L0)^2 + deta2^2) over this long', 0.1, 600.0, change=LIVE),
    Spec('mpc.monitor_bound', float, '-',
         'model-mismatch monitor: a mismatch above this trips it (mpc.mode auto: K_GL goes '
         'out with the reason model_mismatch, WARN once; mpc: reported only)', 1e-3, 10.0,
         change=LIVE),
    Spec('mpc.monitor_clear', float, '-',
         'model-mismatch monitor: it returns (INFO once) when the mismatch of its prediction '
         'of K_GL is below this times mpc.monitor_bound (hysteresis)', 0.01, 1.0, change=LIVE),
    Spec('mpc.monitor_ratio', float, '-',
         'model-mismatch monitor: it trips also when the error of the MPC\'s predictions '
         '(over a quarter window or more) exceeds this times the error of the model\'s '
         'predictions of K_GL\'s own commands, once K_GL has flown a window', 1.0, 100.0,
         change=LIVE),
    Spec('mpc.monitor_hold', float, 's',
         'model-mismatch monitor: handed over at least this long after a trip; x4 (up to '
         '64x) for a relapse, a trip within 4 holds after a return', 0.0, 3600.0, change=LIVE),
    Spec('mpc.monitor_tracking', float, '-', 'model monitor, like with like: trip when the '
         "MPC's RMS d exceeds this x K_GL's on the same stretches of the path (its last lap "
         "against K_GL's last laps there, mpc.monitor_stretches; without a path position: "
         "over mpc.monitor_tracking_window against K_GL's last full window); the return "
         'after such a loss needs evidence (the model predicts K_GL better) or a retry hold '
         'x4 per loss; while the MPC tracks better, a prediction error does not trip '
         '(0: off, the prediction error alone)', 0.0, 100.0, change=LIVE),
    Spec('mpc.monitor_tracking_window', float, 's', "model monitor: each law's tracking RMS "
         'is over this long (about a lap) when the step has no path position', 0.1, 3600.0,
         change=LIVE),
    Spec('mpc.monitor_stretches', int, '-', 'model monitor: bins of the path position s '
         "the MPC's and K_GL's tracking are compared on (kite_mpc.lap_tracking)", 2, 1000,
         change=LIVE),
    Spec('mpc.monitor_burst', float, '-', "model monitor: share of the bins compared with "
         'the largest excess left out of the broad test (a burst, a gust: no trip); a loss '
         'there lasting more than a lap still trips', 0.0, 0.49, change=LIVE),
    Spec('record_file', str, '-',
         "CSV with one row per MPC tick ('' = no recording)", change=START),
    Spec('autostart', bool, '-',
         'mpc node (a lifecycle node): configure and activate itself at start (simulation); '
         'false: start unconfigured and command roll_cmd only once configured and activated '
         'through its change_state service (ros2 lifecycle set); the controller with '
         'external_kite never activates itself', change=START),
    # -- every node ------------------------------------------------------------------
    Spec('input.max_future_stamp', float, 's',
         'a message stamped further than this in the future is rejected', 0.0, 10.0,
         change=LIVE),
    Spec('diagnostics.period', float, 's', 'period of /diagnostics', 0.05, 60.0, change=START),
    Spec('visual.path_points', int, '-', 'poses in reference_path', 2, 10000, change=START),
    Spec('visual.trail_length', int, '-', 'poses kept in kite_trail', 1, 10000, change=START),
    Spec('visual.trail_period', float, 's', 'period of kite_trail (and of its samples)',
         0.01, 60.0, change=START),
    # -- controller executable -------------------------------------------------------
    Spec('external_kite', bool, '-',
         'true: control an external kite (no simulated plant in the controller)',
         change=START),
    Spec('run_duration', float, 's', 'controller exits (code 0) after this time; 0 = run '
         'until stopped', 0.0, 1e7, change=START),
    Spec('status_period', float, 's', 'period of the controller status line', 0.1, 3600.0,
         change=START),
    Spec('executor', str, '-',
         "controller: what spins each node on its thread: rclpy's SingleThreadedExecutor "
         "(single_threaded) or its experimental C++ EventsExecutor (events: faster "
         'hand-over between the nodes)', choices=('single_threaded', 'events'),
         change=START),
    # -- operating: manual override and safety envelope (kite_mpc.command_output) ----
    Spec('manual.enabled', bool, '-',
         'listen to roll_cmd_manual (a pilot\'s teleop); false: it is ignored (counted as '
         'manual_rejected_disabled)', change=LIVE),
    Spec('manual.timeout', float, 's',
         'a roll_cmd_manual command wins over mpc.mode while younger than this (by its '
         'arrival); then control returns to the mode, rate limited (bumpless)', 0.01, 10.0,
         change=LIVE),
    Spec('envelope.enabled', bool, '-',
         'the safety envelope: outside it the kite escapes (priority over manual and '
         'mpc.mode); false: it never trips', change=LIVE),
    Spec('envelope.min_elevation', float, 'rad',
         'an elevation beta below this trips the envelope', 0.5 * _DEG, 80.0 * _DEG,
         change=LIVE),
    Spec('envelope.max_window_angle', float, 'rad',
         'an angle from the wind-window centre (downwind, on the ground: acos(cos(beta) '
         'cos(phi))) above this trips the envelope', 5.0 * _DEG, 89.0 * _DEG, change=LIVE),
    Spec('envelope.max_distance', float, 'm',
         'a cross-track distance |d| above this trips the envelope', 1.0, 1e5, change=LIVE),
    Spec('envelope.margin_angle', float, 'rad',
         'hysteresis: back to normal control only once the elevation and the window angle '
         'are this far inside their limits', 0.0, 20.0 * _DEG, change=LIVE),
    Spec('envelope.margin_distance', float, 'm',
         'hysteresis: back to normal control only once |d| is this far inside '
         'envelope.max_distance', 0.0, 1e4, change=LIVE),
    Spec('envelope.escape_azimuth', float, 'rad',
         'azimuth phi of the point the escape steers to (towards the window centre)',
         -90.0 * _DEG, 90.0 * _DEG, change=LIVE),
    Spec('envelope.escape_elevation', float, 'rad',
         'elevation beta of the point the escape steers to (up); the point must lie inside '
         'the envelope by its margin', 0.5 * _DEG, 89.0 * _DEG, change=LIVE),
    Spec('envelope.escape_heading_band', float, 'rad',
         'the escape turns with full roll while its heading error to the escape point '
         'exceeds this, proportionally within it', 1.0 * _DEG, 180.0 * _DEG, change=LIVE),
    Spec('envelope.loiter_roll', float, 'rad',
         'constant roll of the loiter circle the escape flies at the escape point (or '
         'without a fresh kite state); at most kite.psi_max', 0.5 * _DEG, 80.0 * _DEG,
         change=LIVE),
    Spec('bag_file', str, '-',
         "MCAP bag (ROS 2 profile, as rosbag2 writes it) of the package's topics, written "
         "by the recorder node (the controller adds it when set); a name without .mcap: a "
         "rosbag2 folder (NAME/NAME_0.mcap + metadata.yaml); '' = no bag",
         change=START),
    # -- excite executable (kite_mpc.flightlog.excitation) ---------------------------
    Spec('excitation.kind', str, '-', 'excite: the roll offset added to K_GL: steps (random '
         '+-amplitude levels), rate (the levels alternating: steps of 2 amplitude that drive '
         'the actuator into its rate limit) or chirp (exponential sweep f_start -> f_end)',
         choices=('steps', 'chirp', 'rate'), change=START),
    Spec('excitation.amplitude', float, 'rad', 'excite: size of the roll offset', 0.001,
         30.0 * _DEG, change=START),
    Spec('excitation.start', float, 's', 'excite: the manoeuvre starts this long after the '
         'first command', 0.0, 3600.0, change=START),
    Spec('excitation.duration', float, 's', 'excite: length of the manoeuvre (then K_GL '
         'alone)', 0.1, 3600.0, change=START),
    Spec('excitation.dwell', float, 's', 'excite, steps: shortest hold of one level (each '
         'level 1-3 times this)', 0.01, 60.0, change=START),
    Spec('excitation.f_start', float, 'Hz', 'excite, chirp: first frequency', 0.001, 50.0,
         change=START),
    Spec('excitation.f_end', float, 'Hz', 'excite, chirp: last frequency', 0.001, 50.0,
         change=START),
    # -- the lap-indexed residual learner (LearningParams; kite_mpc.residual) ---------
    Spec('learning.enabled', bool, '-', 'learn the lateral-acceleration residual and the speed '
         'as functions of the position on the path (lap after lap) and compose them into the '
         "MPC's prediction model (docs/learning.md)"),
    Spec('learning.basis', str, '-', 'periodic basis in s / L: hat (piecewise linear on '
         'learning.size nodes) or fourier (learning.size = 2 harmonics + 1)',
         choices=('hat', 'fourier'), change=LIVE),
    Spec('learning.size', int, '-', 'basis functions M (hat: path segments; another size or '
         'basis drops the learned profile)', 4, 400, change=LIVE),
    Spec('learning.window', float, 's', 'one least-squares equation per tick over the heading '
         'change of the last this long', 0.01, 10.0, change=LIVE),
    Spec('learning.memory', float, 's', 'forgetting time constant of the least squares',
         1.0, 1e6, change=LIVE),
    Spec('learning.ridge', float, '-', 'regularisation eps of (R + eps I): an uncovered '
         'weight decays to 0', 1e-6, 1e6, change=LIVE),
    Spec('learning.min_samples', float, '-', 'coverage: samples (ticks, forgetting) per path '
         'segment before the correction acts (all segments needed)', 0.0, 1e6, change=LIVE),
    Spec('learning.max_fraction', float, '-', 'the correction is clipped to this x abar (what '
         'the lift can do)', 0.0, 2.0, change=LIVE),
    Spec('learning.min_correction', float, '-', 'the correction acts only if its RMS over '
         'the path is at least this x abar (smaller: the model is right enough)', 0.0, 1.0,
         change=LIVE),
    Spec('learning.gate', float, '-', 'refuse a sample whose innovation exceeds this x its '
         'RMS (outliers)', 0.1, 100.0, change=LIVE),
    Spec('learning.confidence', float, '-', 'the correction is off while the innovations '
         'of the last learning.confidence_time exceed this x their RMS (a gust the profile '
         'does not describe; 0: never off)', 0.0, 100.0, change=LIVE),
    Spec('learning.confidence_time', float, 's', 'time constant of those recent innovations',
         0.05, 600.0, change=LIVE),
    Spec('learning.eta2_max', float, 'rad', 'learn only while |eta2| is below this (tracking)',
         0.01, math.pi, change=LIVE),
    Spec('learning.min_speed', float, 'm/s', 'learn only above this speed', 0.0, 100.0,
         change=LIVE),
    Spec('learning.speed', bool, '-', 'the learned speed profile is the speed along the '
         'horizon (else mpc.speed_model), where it predicted the measured speed better than '
         'the held speed (per segment and over the path, by 10 %)', change=LIVE),
    Spec('learning.file', str, '-', "learned profile (JSON) loaded at start, saved every "
         "learning.save_period and at shutdown, removed by ~/reset_learning ('' = none)",
         change=START),
    Spec('learning.save_period', float, 's', 'save the learned profile this often (0: only at '
         'shutdown)', 0.0, 1e6, change=START),
    Spec('excitation.max_distance', float, 'm', 'excite: no offset while |d| is above this '
         '(the law alone brings the kite back)', 0.1, 1000.0, change=START),
    Spec('excitation.min_elevation', float, 'rad', 'excite: no offset while the kite is '
         'below this elevation', 0.0, 80.0 * _DEG, change=START),
    Spec('excitation.seed', int, '-', 'excite, steps: seed of the level sequence', 0,
         2 ** 31 - 1, change=START),
    # -- link_emulator (kite_mpc.link) and steering_buffer (kite_mpc.steering) --------
    Spec('link.kite_domain', int, '-', 'link_emulator: ROS domain id of the kite side (the '
         'process\'s ROS_DOMAIN_ID is the ground side)', 0, 232, change=START),
    Spec('link.uplink_topics', str, '-', 'link_emulator: kite -> ground topics, comma '
         'separated, each name or name:type (sensor_msgs/msg/JointState) or '
         'name:type:ground_name', change=START),
    Spec('link.downlink_topics', str, '-', 'link_emulator: ground -> kite topics, as '
         'link.uplink_topics (name:type:kite_name renames on the kite side)', change=START),
    Spec('link.seed', int, '-', 'link_emulator: seed of both directions\' random numbers',
         0, 2 ** 31 - 1, change=START),
    Spec('link.outage_duration', float, 's', 'link_emulator: length of each outage (both '
         'directions; 0: none)', 0.0, 3600.0, change=START),
    Spec('link.outage_period', float, 's', 'link_emulator: an outage every this long (0: a '
         'single one)', 0.0, 3600.0, change=START),
    Spec('link.outage_start', float, 's', 'link_emulator: the first outage begins this long '
         'after the start', 0.0, 3600.0, change=START),
    Spec('link.max_queue', int, '-', 'link_emulator: most packets in flight per direction '
         '(more are dropped, counted as overflow)', 1, 100000, change=START),
) + tuple(
    spec for side in ('uplink', 'downlink') for spec in (
        Spec(f'link.{side}.loss', float, '-', f'link_emulator: {side} mean loss rate', 0.0,
             0.99, change=START),
        Spec(f'link.{side}.loss_model', str, '-', f'link_emulator: {side} loss process',
             choices=('bernoulli', 'gilbert_elliott'), change=START),
        Spec(f'link.{side}.burst_length', float, '-', f'link_emulator: {side} mean loss '
             'burst [packets] (gilbert_elliott)', 1.0, 1000.0, change=START),
        Spec(f'link.{side}.delay', float, 's', f'link_emulator: {side} fixed delay', 0.0,
             10.0, change=START),
        Spec(f'link.{side}.jitter', float, 's', f'link_emulator: {side} extra delay, '
             'uniform in [0, jitter]', 0.0, 10.0, change=START),
        Spec(f'link.{side}.duplicate', float, '-', f'link_emulator: {side} probability of '
             'a second copy', 0.0, 1.0, change=START),
        Spec(f'link.{side}.reorder', bool, '-', f'link_emulator: {side} delays may cross '
             '(false: first in, first out)', change=START))
) + (
    Spec('steering.rate', float, 'Hz', 'steering_buffer: roll_cmd to the actuator this '
         'often', 1.0, 1000.0, change=START),
    Spec('steering.max_age', float, 's', 'steering_buffer: oldest plan (by the stamp of '
         'the state it answers) or roll_cmd (by arrival) that is played', 0.01, 60.0,
         change=LIVE),
    Spec('steering.hold', float, 's', 'steering_buffer: then the last command is held '
         'this long, then steering.safe_roll', 0.0, 60.0, change=LIVE),
    Spec('steering.safe_roll', float, 'rad', 'steering_buffer: the safe command, this '
         'roll in the last turn direction (a loiter circle; 0 = wings level); at most '
         'kite.psi_max', 0.0, 80.0 * _DEG, change=LIVE),
    Spec('steering.splice_rate_share', float, '-', 'steering_buffer: the first plan after '
         'hold or the safe roll is spliced onto the command flying, the step decaying at '
         'this share of kite.roll_rate_max (the roll rate the splice adds)', 0.01, 1.0,
         change=LIVE),
)

SPEC_BY_NAME: Dict[str, Spec] = {s.name: s for s in SPECS}

#: the parameters of the core KiteParams.
KITE = ('kite.mass', 'kite.wing_area', 'kite.lift_coefficient', 'kite.air_density',
        'kite.psi_max', 'kite.roll_rate_max')

#: parameters each node declares (a name ending in '.' selects a whole group).
PLANT_NODE = KITE + ('kite.tether_length', 'plant.', 'diagnostics.')
GUIDANCE_NODE = KITE + ('kite.tether_length', 'path.', 'guidance.', 'estimator.', 'input.',
                        'diagnostics.', 'visual.')
MPC_NODE = KITE + ('kite.tether_length', 'path.', 'guidance.lookahead', 'guidance.saturation',
                   'mpc.', 'input.', 'diagnostics.', 'record_file', 'autostart',
                   'manual.', 'envelope.', 'learning.')
CONTROLLER_NODE = ('external_kite', 'run_duration', 'status_period', 'executor', 'bag_file')
EXCITE_NODE = KITE + ('mpc.sample_period', 'mpc.state_timeout', 'excitation.')
LINK_NODE = ('link.', 'diagnostics.')
STEERING_NODE = ('kite.psi_max', 'kite.roll_rate_max', 'steering.', 'diagnostics.')


def select(selectors: Iterable[str]) -> Tuple[Spec, ...]:
    """Return the specs named by ``selectors`` (exact names or 'group.' prefixes), in order."""
    selectors = tuple(selectors)
    chosen = [s for s in SPECS
              if any(s.name == k or (k.endswith('.') and s.name.startswith(k))
                     for k in selectors)]
    for k in selectors:
        if not k.endswith('.') and k not in SPEC_BY_NAME:
            raise KeyError(f'no parameter spec {k!r}')
    return tuple(chosen)
