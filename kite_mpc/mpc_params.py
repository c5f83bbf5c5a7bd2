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
The MPC's parameters (:class:`MpcParams`, the ``mpc.*`` of config/kite_mpc.yaml) and their checks.

Plain data, no CasADi: what :class:`kite_mpc.mpc.MpcController` builds its OCP, solver,
acceptance and deadline from; :mod:`kite_mpc.mpc` hands these names on.
"""

from dataclasses import dataclass

from kite_mpc import local_model as lm
from kite_mpc.ocp_types import COSTS, SOLVERS
from kite_mpc.speed_profile import SPEED_MODELS


#: how much the solver does per tick (MpcParams.iteration_mode)
ITERATION_MODES = ('converged', 'rti')
#: who commands: K_GL alone, the MPC whenever accepted, the MPC under the model monitor
MODES = ('guidance', 'mpc', 'auto')
#: MpcParams fields a running controller takes without a rebuild (MpcController.retune)
LIVE_FIELDS = ('mode', 'monitor_lead', 'monitor_window', 'monitor_bound', 'monitor_clear',
               'monitor_ratio', 'monitor_hold', 'monitor_tracking', 'monitor_tracking_window',
               'monitor_stretches', 'monitor_burst')


@dataclass(frozen=True)
class MpcParams:
    """Parameters of the MPC (OCP, solver, acceptance, deadline)."""

    mode: str = 'auto'                 # [-] 'guidance' | 'mpc' | 'auto' (MODES)
    horizon: float = 2.0               # [s] T, prediction horizon
    intervals: int = 20                # [-] N, shooting intervals (h = T / N)
    rk4_substeps: int = 1              # [-] RK4 steps per interval
    solver: str = 'fatrop'             # [-] 'fatrop' | 'ipopt' | 'sqpmethod' (qrqp)
    cost: str = 'strict_lyapunov'      # [-] 'lyapunov' (G = V, L = -Vdot) | 'quadratic' |
    #                                    'strict_lyapunov' (G = V_eps, L = -dV_eps/dt, notes §5)
    cost_epsilon: float = 0.75         # [-] eps of V_eps (strict_lyapunov), in [0, 1]
    cost_control_weight: float = 0.03  # [-] w of (v^3 / L0) w (u / abar)^2 added to L_eps
    guidance_saturation: str = 'published'  # [-] K_GL in S2/S3 the model assumes
    #                                    (local_model.SATURATIONS; the guidance law's own)
    max_iterations: int = 50           # [-] solver iteration limit
    iteration_mode: str = 'converged'  # [-] 'converged' | 'rti': at most rti_iterations per
    #                                    tick from the shifted previous solution, the iterate
    #                                    used if it passes the exact checks (converged or not)
    rti_iterations: int = 1            # [-] solver iterations per tick in 'rti' mode
    roll_lag: float = 0.0              # [s] first-order roll lag of the model (0: none, the
    #                                    paper's); the actual acceleration is a third state
    roll_rate_weight: float = 0.0      # [-] w_r of (v^3 / L0) w_r ((command - a) / abar)^2,
    #                                    the lagged roll's rate (roll_lag > 0 only)
    speed_model: str = 'held'          # [-] 'held' | 'wind_window': the speed along the
    #                                    horizon (kite_mpc.speed_profile; given by the caller)
    reel_out_factor: float = 1.0 / 3.0  # [-] f of the wind-window speed model
    command_rate_weight: float = 0.0   # [-] w_c of (v^3 / L0) h w_c (step / abar)^2 per
    #                                    interval, step = its command - the one before (the
    #                                    first: - the last command sent)
    tolerance: float = 1e-3            # [-] solver tolerance (scaled NLP)
    barrier_init: float = 1e-3         # [-] initial barrier parameter (fatrop, ipopt)
    smoothing: float = 0.05            # [-] half-width of the C1 corners in the solver
    terminal_margin: float = 0.0       # [-] tightening of x(T) in S1 inside the solver
    terminal_tolerance: float = 1e-3   # [rad] accept |eta(T)| <= eta_bar(T) + this
    bound_tolerance: float = 0.05      # [-] accept |a_s + u| <= (1 + this) abar per node
    jit: bool = True                   # [-] compile the NLP to C (cached on disk)
    jit_compiler: str = 'gcc'          # [-] C compiler for jit
    jit_flags: str = '-O1'             # [-] compiler flags for jit, space separated (cache key)
    cache_dir: str = ''                # [-] compiled-code cache ('' = ~/.cache/kite_mpc)
    solver_wall_time: float = 0.05     # [s] Ipopt max_wall_time (others: max_iterations)
    acceptance_reserve: float = 2e-4   # [s] budget kept back for the acceptance check
    switch_interval: float = 1e-4      # [s] sys.setswitchinterval set by the controller
    spin_wait: float = 2e-3            # [s] poll for the answer this long, then block (and the
    #                                    native worker's spin when armed, see kite_mpc.handoff)
    native_handoff: bool = True        # [-] solve in a worker that never leaves C (handoff.py)
    generated_solver: bool = True      # [-] fatrop + jit: the whole solver as generated C code
    wake_ahead: bool = True            # [-] native worker: awake around the next periodic step
    weight_distance: float = 1.0       # [1/s] quadratic cost: (d / L0)^2
    weight_heading: float = 1.0        # [1/s] quadratic cost: (2 sin(eta2 / 2))^2
    weight_control: float = 0.1        # [1/s] quadratic cost: (u / abar)^2
    terminal_weight_distance: float = 1.0  # [-] quadratic terminal cost: (d / L0)^2
    terminal_weight_heading: float = 1.0   # [-] quadratic terminal cost: (2 sin(eta2/2))^2
    dead_time: float = 0.05            # [s] actuator dead time: x0 propagated through it with
    #                                    the commands already sent (kite_mpc.prediction_model)
    rate_limit: bool = True            # [-] the roll command's rate limit kite.roll_rate_max
    #                                    in the model (held commands, a constraint on steps)
    gravity: float = 0.0               # [m/s^2] g of gravity's turn rate (0: none; 9.80665)
    disturbance: bool = False          # [-] the estimator's lateral acceleration bias in the
    #                                    model (offset-free; step's accel_bias)
    monitor_lead: float = 1.0          # [s] the model monitor checks the prediction this far
    #                                    ahead (kite_mpc.monitor; at most the horizon)
    monitor_window: float = 6.0        # [s] its RMS error is over this long
    monitor_bound: float = 0.3         # [-] trip (mode auto: hand over to K_GL) above this
    monitor_clear: float = 0.5         # [-] return below this x monitor_bound (hysteresis)
    monitor_ratio: float = 1.5         # [-] trip also when the MPC's error exceeds this x the
    #                                    model's error for K_GL's own commands (once known)
    monitor_hold: float = 20.0         # [s] at least this long handed over (x4 for a trip
    #                                    that follows a return closely)
    monitor_tracking: float = 1.05     # [-] trip when the MPC tracks worse than this x K_GL
    #                                    did (RMS d over the tracking window; 0: off)
    monitor_tracking_window: float = 20.0  # [s] the tracking RMS of each law is over this long
    #                                    (without a path position; with one: a lap)
    monitor_stretches: int = 20        # [-] bins of the path position the tracking of the
    #                                    MPC and K_GL is compared on (kite_mpc.lap_tracking)
    monitor_burst: float = 0.2         # [-] share of those bins a burst may cover (left out)
    learning: object = None            # [-] residual.LearningParams (learning.*; None: off)

    def __post_init__(self):
        checks = [
            (self.mode in MODES, f'mode must be one of {MODES}'),
            (self.horizon > 0.0, 'horizon must be > 0'),
            (self.intervals >= 1, 'intervals must be >= 1'),
            (self.rk4_substeps >= 1, 'rk4_substeps must be >= 1'),
            (self.solver in SOLVERS, f'solver must be one of {SOLVERS}'),
            (self.cost in COSTS, f'cost must be one of {COSTS}'),
            (0.0 <= self.cost_epsilon <= 1.0, 'cost_epsilon must be in [0, 1]'),
            (self.cost_control_weight >= 0.0, 'cost_control_weight must be >= 0'),
            (self.guidance_saturation in lm.SATURATIONS,
             f'guidance_saturation must be one of {lm.SATURATIONS}'),
            (self.max_iterations >= 1, 'max_iterations must be >= 1'),
            (self.iteration_mode in ITERATION_MODES,
             f'iteration_mode must be one of {ITERATION_MODES}'),
            (self.rti_iterations >= 1, 'rti_iterations must be >= 1'),
            (self.speed_model in SPEED_MODELS, f'speed_model must be one of {SPEED_MODELS}'),
            (0.0 <= self.reel_out_factor < 1.0, 'reel_out_factor must be in [0, 1)'),
            (min(self.roll_lag, self.roll_rate_weight, self.command_rate_weight) >= 0.0,
             'roll_lag, roll_rate_weight and command_rate_weight must be >= 0'),
            (self.tolerance > 0.0 and self.barrier_init > 0.0,
             'tolerance and barrier_init must be > 0'),
            (0.0 < self.smoothing < 1.0, 'smoothing must be in (0, 1)'),
            (0.0 <= self.terminal_margin < 0.5, 'terminal_margin must be in [0, 0.5)'),
            (self.terminal_tolerance >= 0.0 and self.bound_tolerance >= 0.0,
             'terminal_tolerance and bound_tolerance must be >= 0'),
            (self.solver_wall_time > 0.0, 'solver_wall_time must be > 0'),
            (min(self.acceptance_reserve, self.switch_interval, self.spin_wait) >= 0.0,
             'acceptance_reserve, switch_interval and spin_wait must be >= 0'),
            (0.0 <= self.dead_time < 1.0, 'dead_time must be in [0, 1) s'),
            (0.0 <= self.gravity <= 100.0, 'gravity must be in [0, 100] m/s^2'),
            (min(self.weight_distance, self.weight_heading, self.weight_control,
                 self.terminal_weight_distance, self.terminal_weight_heading) >= 0.0,
             'quadratic cost weights must be >= 0'),
            (self.monitor_lead > 0.0, 'monitor_lead must be > 0'),
            (self.monitor_window > 0.0 and self.monitor_bound > 0.0,
             'monitor_window and monitor_bound must be > 0'),
            (0.0 < self.monitor_clear <= 1.0, 'monitor_clear must be in (0, 1]'),
            (self.monitor_ratio >= 1.0, 'monitor_ratio must be >= 1'),
            (self.monitor_hold >= 0.0, 'monitor_hold must be >= 0'),
            (self.monitor_tracking >= 0.0 and self.monitor_tracking_window > 0.0,
             'monitor_tracking must be >= 0 and monitor_tracking_window > 0'),
            (int(self.monitor_stretches) == self.monitor_stretches
             and 2 <= self.monitor_stretches <= 1000 and 0.0 <= self.monitor_burst < 0.5,
             'monitor_stretches must be an integer in 2-1000, monitor_burst in [0, 0.5)'),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)
