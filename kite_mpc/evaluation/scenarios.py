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
Closed-loop scenarios, run headless on the core (no ROS) and faster than real time.

One run: the plant (:func:`kite_mpc.plants.make_plant`: the kinematic
:class:`kite_mpc.plant.KitePlant`, or :class:`kite_mpc.dynamic_plant.DynamicPlant` for
the ``*_dynamic`` scenarios) starts at a chosen offset from the path; at every tick
``t_k = k delta`` the guidance law evaluates the measurement ``plant.measure()``, the
controller decides a roll command, and ``plant.advance(roll, delta)`` integrates the
plant to the next tick (the command is held, as the ROS nodes do). A plant that fails
(:class:`kite_mpc.plant.PlantFailure`: ground hit, non-finite state) ends the run; the
trajectory so far is kept and ``meta['failure']`` says why (None otherwise). The MPC
gets the tick budget and its wall-clock solve time is judged against it, exactly as in
the ``mpc`` node.

The system configuration (:class:`Setup`) is read from the package's
``config/kite_mpc.yaml`` -- the defaults the nodes run with -- so the evaluation
judges what ``ros2 run kite_mpc controller`` flies.
"""

from dataclasses import dataclass, field, replace
import functools
import math
import os
from pathlib import Path

import numpy as np

from kite_mpc.command_output import CommandOutput, EnvelopeParams, OutputParams, Pose
from kite_mpc.delay import DelayedGuidance
from kite_mpc.estimator import EstimatorParams, KiteEstimator
from kite_mpc.evaluation import headless
from kite_mpc.evaluation.controllers import Observation, PathGeometry
from kite_mpc.evaluation.metrics import CaptureParams, Trajectory
from kite_mpc.guidance import GuidanceLaw, GuidanceParams
from kite_mpc.local_model import KiteParams
from kite_mpc.path import make_path, PathParams
from kite_mpc.plant import NOISY_FIDELITIES, PlantFailure, PlantParams
from kite_mpc.plants import make_plant

#: [m] tether of the great-circle scenarios: a 40 s run at 25 m/s stays above the ground
#: (a great circle reaches the horizon 90 deg = pi r / 2 from its highest point).
GREAT_CIRCLE_TETHER = 600.0
#: [rad] highest point (centre) of the great-circle path.
GREAT_CIRCLE_ELEVATION = math.radians(30.0)


@dataclass(frozen=True)
class Setup:
    """The system every run uses (kite, path, guidance, plants, MPC, timing)."""

    kite: KiteParams                  # [-] kite data
    tether_length: float              # [m] tether of the figure-of-eight scenarios
    path: PathParams                  # [-] the figure-of-eight (the nodes' path)
    guidance: GuidanceParams          # [-] L0 and the projection
    plant: PlantParams                # [-] the paper-faithful plant
    realistic: PlantParams            # [-] the realistic plant (wind window, lag, gusts, noise)
    mpc: object                       # [-] MpcParams (None if kite_mpc.mpc is unavailable)
    sample_period: float = 0.05       # [s] delta: one command per tick
    budget: float = 0.03              # [s] MPC solve budget per tick (the deadline)
    budget_mode: str = 'wall_clock'   # [-] 'wall_clock' (the budget is a deadline) |
    #                                   'deterministic' (no deadline: the iteration cap
    #                                   decides, the same metrics on any machine)
    fixed_l1: float = 30.0            # [m] L1 of the fixed-L1 guidance
    command_delay: float = 0.0        # [s] from the sample to the command taking effect
    #                                   (0: the paper's sampled-data loop; the ROS mpc
    #                                   node publishes when accepted, ~17 ms after the state)
    compensate_delay: bool = False    # [-] K_GL is predicted over a delay: the loop's
    #                                   guidance.command_delay > 0 (set, load_setup)
    driver_tick: float = 0.0          # [s] the kite side takes a new command only at its own
    #                                   ticks, this often (a driver's timer; 0: at once)
    driver_phase: float = 0.0         # [s] its first tick after the start
    capture: CaptureParams = field(default_factory=CaptureParams)  # [-] capture thresholds
    estimator: EstimatorParams = field(default_factory=EstimatorParams)  # [-] state estimate
    #                                   before guidance and MPC (enabled: every scenario)
    envelope: EnvelopeParams = field(default_factory=EnvelopeParams)  # [-] safety envelope of
    #                                   the output stage (with the rate limit kite.roll_rate_max)
    dynamic: PlantParams = None       # [-] the dynamic plant (forces; None: realistic's
    #                                   fields with fidelity 'dynamic')
    plant_fidelity: str = 'paper'     # [-] the files' plant.fidelity: what the plant node
    #                                   flies, and the 'parameters' scenario

    @property
    def lookahead(self):
        """Return L0 [m]."""
        return self.guidance.lookahead


def default_config_file():
    """Return the kite_mpc.yaml the nodes load (installed share, else the source tree)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        candidate = Path(get_package_share_directory('kite_mpc')) / 'config' / 'kite_mpc.yaml'
        if candidate.is_file():
            return str(candidate)
    except Exception:  # noqa: BLE001 - not installed: fall back to the source tree
        pass
    candidate = Path(__file__).resolve().parents[2] / 'config' / 'kite_mpc.yaml'
    return str(candidate) if candidate.is_file() else ''


@functools.lru_cache(maxsize=4)
def _shipped_values(path):
    """Return the values of the shipped YAML ``path`` (read once; not to be changed)."""
    from kite_mpc.nodes import parameters as params
    return params.load_yaml_values(path)


def load_setup(config_file=None, budget=None, fixed_l1=None, capture=None,
               command_delay=0.0, compensate_delay=False, namespace='', driver_tick=0.0):
    """
    Return the :class:`Setup` of ``config_file`` (default: the nodes' kite_mpc.yaml).

    ``config_file``: one parameter file or several (in order), read as the plant,
    guidance and mpc nodes in ``namespace`` read them with ``--params-file`` after the
    shipped YAML (``kite_mpc.nodes.parameters.read_parameter_files``: ``/**`` and node
    sections, wildcards; a name no kite_mpc node declares, a wrong type or two nodes
    given different values raise ParameterError, a ValueError naming it; so does one the
    headless loop does not fly set to another than its shipped value:
    :mod:`kite_mpc.evaluation.headless`). The groups kite, path, guidance, plant, mpc and
    estimator fill the core dataclasses with the nodes' own builders (PlantParams with
    fidelity 'paper');
    ``mpc.sample_period`` and ``mpc.solve_budget`` give delta and the budget unless
    ``budget`` [s] is given. The realistic plant is the same PlantParams with fidelity
    'realistic' (its wind, lag, gust and noise fields apply only then), the dynamic
    plant the same with fidelity 'dynamic'.
    ``fixed_l1`` [m] defaults to L0; ``command_delay`` [s], ``driver_tick`` [s] see
    :class:`Setup` (the loop timing, e.g. :func:`kite_mpc.evaluation.run_bag.bag_timing`).
    ``guidance.command_delay`` of the files is flown as the guidance node flies it: K_GL
    (alone) at the state predicted that far (kite_mpc.delay.DelayedGuidance), the MPC's
    input the state itself (the MPC predicts x0 over mpc.dead_time); ``compensate_delay``
    sets it to ``command_delay`` (the command line's delay compensation).
    """
    from kite_mpc.nodes import parameters as params   # the one loader (ROS-free)
    from kite_mpc.nodes.parameter_checks import ParameterError
    # a partial config changes only what it names: the rest is the shipped YAML
    overlays = [config_file] if isinstance(config_file, (str, os.PathLike)) else config_file
    values = params.load_layered(default_config_file(), *map(str, overlays or ()),
                                 namespace=namespace)
    shipped = _shipped_values(default_config_file())
    for name, value, what in headless.refused(values, shipped):
        raise ParameterError(name, f'{value!r} is not flown headless ({what}); evaluate would '
                             'fly another loop than the nodes: leave it at its shipped value '
                             'or fly it through the nodes (docs/parameters.md, "headless")')
    kite = params.kite_params(values)
    path = params.path_params(values)
    guidance = params.guidance_params(values)
    if compensate_delay and command_delay > 0.0:   # K_GL over the loop's delay, as the node
        guidance = replace(guidance, command_delay=float(command_delay))
    plant = replace(params.plant_params(values), fidelity='paper')
    tether = plant.tether_length
    realistic = replace(plant, fidelity='realistic')
    try:
        mpc = params.mpc_params(values)
    except ImportError:
        mpc = None
    sample_period = float(values.get('mpc.sample_period', 0.05))
    if budget is None:
        budget = float(values.get('mpc.solve_budget', getattr(mpc, 'solve_budget', 0.03)))
    estimator = params.estimator_params(values)
    return Setup(kite=kite, tether_length=tether, path=path, guidance=guidance, plant=plant,
                 realistic=realistic, mpc=mpc, sample_period=sample_period,
                 budget=float(budget),
                 fixed_l1=float(guidance.lookahead if fixed_l1 is None else fixed_l1),
                 command_delay=float(command_delay),
                 compensate_delay=guidance.command_delay > 0.0,
                 driver_tick=float(driver_tick),
                 capture=capture or CaptureParams(), estimator=estimator,
                 envelope=params.envelope_params(values),
                 dynamic=replace(plant, fidelity='dynamic'),
                 plant_fidelity=str(values['plant.fidelity']))


def override(setup, saturation=None, epsilon=None, estimator=None):
    """
    Return ``setup`` with K_GL's S2/S3 roll (law and MPC model) and/or eps of V_eps set.

    ``saturation``: 'published' | 'continuous' (``local_model.SATURATIONS``);
    ``epsilon`` [-]: ``MpcParams.cost_epsilon``; ``estimator`` [-]: True / False switches
    the state estimate on / off; None leaves a value as configured.
    """
    if estimator is not None:
        setup = replace(setup, estimator=replace(setup.estimator, enabled=bool(estimator)))
    if saturation is not None:
        setup = replace(setup, guidance=replace(setup.guidance, saturation=saturation))
        if setup.mpc is not None:
            setup = replace(setup, mpc=replace(setup.mpc, guidance_saturation=saturation))
    if epsilon is not None and setup.mpc is not None:
        setup = replace(setup, mpc=replace(setup.mpc, cost_epsilon=float(epsilon)))
    return setup


# --------------------------------------------------------------------------- scenarios

@dataclass(frozen=True)
class Scenario:
    """One closed-loop experiment: path, plant, start and length."""

    name: str                   # [-] short name (table rows, file names)
    description: str            # [-] one line for the README
    path_kind: str              # [-] 'eight' (the nodes' path) or 'great_circle'
    fidelity: str               # [-] 'paper', 'realistic' or 'dynamic'
    s0: float                   # [m] arc length of Q at the start (< 0: before s = 0), or
    #                             a fraction of the path length if s0_is_fraction
    d0: float                   # [m] initial cross-track distance (> 0 left of travel)
    heading0: float             # [rad] initial heading error, eta2 or eta (heading0_ref)
    duration: float             # [s] simulated time
    heading0_ref: str = 'eta2'  # [-] 'eta2': to the path tangent; 'eta': to L1 (section 2.3)
    s0_is_fraction: bool = False  # [-] s0 given as a fraction of the path length
    stop_on_capture: bool = False  # [-] end the run once captured (domain of attraction)

    def start(self, path, lookahead):
        """Return (s0 [m], d0 [m], eta2_0 [rad]) on ``path`` with L0 = ``lookahead``."""
        s0 = self.s0 * path.length if self.s0_is_fraction else self.s0
        eta2 = self.heading0
        if self.heading0_ref == 'eta':   # eta = eta2 + atan(d / L0) (notes §1.5)
            eta2 = self.heading0 - math.atan(self.d0 / lookahead)
        return float(s0), float(self.d0), float(math.atan2(math.sin(eta2), math.cos(eta2)))


def scenario_list(quick=False):
    """Return the README scenarios (shorter runs with ``quick``)."""
    long_, short = (16.0, 12.0) if quick else (40.0, 30.0)
    deg = math.radians
    return [
        Scenario('gc_offset', 'great circle, paper plant, 15 m left of the path, parallel',
                 'great_circle', 'paper', -300.0, 15.0, 0.0, short),
        Scenario('gc_far', 'great circle, paper plant, 60 m right of the path (beyond the '
                 'fixed L1), parallel', 'great_circle', 'paper', -300.0, -60.0, 0.0, short),
        Scenario('gc_away', 'great circle, paper plant, 30 m left, flying away from the '
                 'path (eta = 170 deg)', 'great_circle', 'paper', -300.0, 30.0, deg(170.0),
                 short, heading0_ref='eta'),
        Scenario('eight_paper', 'figure-of-eight, paper plant, 15 m left at the crossing, '
                 'eta2 = -20 deg', 'eight', 'paper', 0.0, 15.0, deg(-20.0), long_),
        Scenario('eight_realistic', 'figure-of-eight, realistic plant (wind-window speed, '
                 'roll lag, gusts, noise), same start', 'eight', 'realistic', 0.0, 15.0,
                 deg(-20.0), long_),
        Scenario('eight_dynamic', 'figure-of-eight, dynamic plant (point mass driven by '
                 'forces: gravity, shear, gusts, actuator dead time and rate limit, biased '
                 'noise), same start', 'eight', 'dynamic', 0.0, 15.0, deg(-20.0), long_),
        Scenario('eight_away', 'figure-of-eight, paper plant, 30 m outside a lobe tip, flying '
                 'away from the path (eta = 175 deg)', 'eight', 'paper', 0.25, 30.0, deg(175.0),
                 long_, heading0_ref='eta', s0_is_fraction=True),
    ]


#: the scenario of the parameter files (not in the default list): the plant node's start
#: ``plant.initial_*`` and its ``plant.fidelity``, with the run's seed as ``plant.seed``
PARAMETERS = 'parameters'


def parameters_scenario(quick=False):
    """Return the scenario the nodes fly: start and plant from the parameter files."""
    return Scenario(PARAMETERS, "the nodes' flight: the figure-of-eight from plant.initial_* "
                    'on the plant.fidelity of the parameter files', 'eight', PARAMETERS,
                    0.0, 0.0, 0.0, 16.0 if quick else 40.0)


def scenarios_by_name(names, quick=False, duration=None):
    """
    Return the scenarios called ``names`` (all if None); ``duration`` [s] overrides theirs.

    ``'parameters'`` (:func:`parameters_scenario`) is chosen only by its name.
    """
    every = {s.name: s for s in scenario_list(quick)}
    every[PARAMETERS] = parameters_scenario(quick)
    unknown = [n for n in (names or []) if n not in every]
    if unknown:
        raise ValueError(f'unknown scenario(s) {unknown}; choose from {sorted(every)}')
    chosen = [every[n] for n in names] if names else scenario_list(quick)
    if duration is not None:
        if not duration > 0.0:
            raise ValueError('duration must be > 0 [s]')
        chosen = [replace(s, duration=float(duration)) for s in chosen]
    return chosen


def great_circle_params():
    """Return the PathParams of the great-circle path (highest point at azimuth 0)."""
    return PathParams(shape='great_circle', center_azimuth=0.0,
                      center_elevation=GREAT_CIRCLE_ELEVATION)


def scenario_path_params(setup, scenario):
    """Return (PathParams, tether length [m]) of a scenario."""
    if scenario.path_kind == 'great_circle':
        return great_circle_params(), GREAT_CIRCLE_TETHER
    if scenario.path_kind == 'eight':
        return setup.path, setup.tether_length
    raise ValueError(f'unknown path kind {scenario.path_kind!r}')


@functools.lru_cache(maxsize=8)
def cached_path(params, tether_length):
    """Return make_path(params, tether_length), built once per process."""
    return make_path(params, tether_length)


def plant_params(setup, scenario, seed):
    """Return the PlantParams of a scenario with ``seed``."""
    _, tether = scenario_path_params(setup, scenario)
    if scenario.fidelity == PARAMETERS:    # the plant node's: plant.fidelity of the files
        scenario = replace(scenario, fidelity=setup.plant_fidelity)
    if scenario.fidelity == 'dynamic':
        base = setup.dynamic if setup.dynamic is not None else \
            replace(setup.realistic, fidelity='dynamic')
    else:
        base = setup.realistic if scenario.fidelity == 'realistic' else setup.plant
    return replace(base, tether_length=tether, seed=int(seed))


def initial_state(path, s0, d0, eta2_0):
    """
    Return (phi, beta, heading) [rad] of a kite d0 [m] beside the path point s0.

    The kite sits on the geodesic normal to the path at s0 (left for d0 > 0); its
    velocity makes the angle eta2_0 (counter-clockwise, towards the left) with the
    path direction carried there. The plant's heading grows clockwise, hence
    ``heading = path heading - eta2_0``.
    """
    phi, beta, heading = path.offset_point(np.mod(s0, path.length), d0)
    return float(phi), float(beta), float(np.mod(heading - eta2_0 + math.pi, 2 * math.pi)
                                          - math.pi)


def simulate(setup, scenario, controller, seed=0, start=None, plant_factory=None):
    """
    Run one closed loop of ``controller`` (an adapter of controllers.py); return a Trajectory.

    ``start`` = (s0, d0, eta2_0) overrides the scenario's start (domain-of-attraction
    grid). ``plant_factory(PlantParams, kite)`` builds the plant in place of
    :func:`kite_mpc.plants.make_plant` (a fitted model: identify's law check). The
    trajectory's meta holds scenario, controller, seed, start, L0,
    ``failure`` (None, or the PlantFailure's 'reason: message' that ended the run early)
    and ``slack`` (the dynamic plant's tether tension went negative at a tick).
    """
    path_params, tether = scenario_path_params(setup, scenario)
    path = cached_path(path_params, tether)
    pp = plant_params(setup, scenario, seed)
    plant = (plant_factory or make_plant)(pp, setup.kite)
    if scenario.fidelity == PARAMETERS and start is None:   # the plant node's own start
        phi0, beta0, chi0 = pp.initial_azimuth, pp.initial_elevation, pp.initial_heading
        s0 = d0 = eta2_0 = math.nan
    else:
        s0, d0, eta2_0 = scenario.start(path, setup.lookahead) if start is None else start
        phi0, beta0, chi0 = initial_state(path, s0, d0, eta2_0)
    plant.reset(phi=phi0, beta=beta0, heading=chi0)
    # as the guidance node: the law at the state, K_GL at it predicted over
    # guidance.command_delay (kite_mpc.delay; docs/design.md, "Who predicts over the delays")
    law = DelayedGuidance(path, setup.kite, setup.guidance, tether)
    noisy = pp.fidelity in NOISY_FIDELITIES
    ahead = setup.guidance.command_delay > 0.0
    # the commands with the time they act: at the kite (after its driver's tick), and as
    # the estimator knows them (sent); each held until the next
    at_kite, known = _Held(), _Held()
    # the true state's own law (metrics): the laws' input is noisy
    truth_law = GuidanceLaw(path, setup.kite, setup.guidance, tether) if noisy else None
    controller.reset()
    delta = setup.sample_period
    ticks = int(round(scenario.duration / delta)) + 1
    cap = setup.capture
    rows = {k: [] for k in ('time', 'phi', 'beta', 'd', 'eta', 'eta2', 'region', 'k_gl',
                            'roll_cmd', 'law', 'reason', 'solve_time', 'objective',
                            'baseline_objective', 'speed', 'step_time', 'd_true',
                            'eta2_true', 'roll', 'phi_true', 'beta_true')}
    inside_since = None
    previous = 0.0
    estimator = KiteEstimator(setup.estimator, setup.kite, tether) \
        if setup.estimator.enabled else None
    # what ships between the laws and the wire: envelope, rate limit (kite_mpc.command_output)
    output = CommandOutput(OutputParams.make(setup.kite, tether, delta, envelope=setup.envelope))
    failure = None
    for k in range(ticks):
        meas = plant.measure()
        if estimator is not None:    # both laws see the same estimate (issue 15 item 3)
            meas = estimator.update(meas)
        # K_GL at the time the command will act (issue 17 item 3), the rest at the state
        g = law.compute(meas, previous, roll=meas.roll if estimator is not None else None,
                        roll_time_constant=setup.estimator.roll_time_constant
                        if estimator is not None else 0.0)
        geometry = None
        if getattr(controller, 'needs_geometry', False) and g.valid:
            geometry = PathGeometry.from_measurement(path, meas, g.s_q, g.d)
        obs = Observation(d=g.d, eta2=g.eta2, speed=g.speed, lift=g.lift, k_gl=g.roll, eta=g.eta,
                          valid=bool(g.valid), reason=str(g.reason), geometry=geometry,
                          curvature=g.curvature, a_s=g.a_s, s_q=g.s_q, path=path,
                          accel_bias=estimator.accel_bias if estimator is not None
                          else math.nan)
        decision = controller.command(obs)
        if ahead and decision.law == 'guidance' and getattr(controller, 'uses_mpc', False):
            # the mpc node's fallback: the guidance message's K_GL (predicted over the delay)
            decision = replace(decision, roll=float(obs.k_gl))
        dec = output.apply(decision, Pose(meas.phi, meas.beta, meas.heading, k * delta),
                           g.d if g.valid else None, k * delta,
                           sent=getattr(controller, 'command_sent', None))
        if truth_law is not None:
            true = plant.true_state()
            gt = truth_law.compute(true.phi, true.beta, true.phi_dot, true.beta_dot)
        else:
            true, gt = meas, g
        d, eta, eta2 = (g.d, g.eta, g.eta2) if g.valid else (math.nan,) * 3
        d_true, eta2_true = (gt.d, gt.eta2) if gt.valid else (math.nan,) * 2
        values = dict(time=k * delta, phi=meas.phi, beta=meas.beta, d=d, eta=eta,
                      eta2=eta2, region=g.region, k_gl=g.roll, roll_cmd=dec.roll,
                      law=dec.law, reason=dec.reason, solve_time=dec.solve_time,
                      objective=dec.objective, baseline_objective=dec.baseline_objective,
                      speed=g.speed, step_time=dec.step_time, d_true=d_true,
                      eta2_true=eta2_true, roll=true.roll, phi_true=true.phi,
                      beta_true=true.beta)
        for key, value in values.items():
            rows[key].append(value)
        if scenario.stop_on_capture:
            # decided: captured (the dwell is complete) or lost (left the kite's domain)
            ok = bool(gt.valid) and abs(gt.d) < cap.d_cap and abs(gt.eta2) < cap.eta_cap
            inside_since = (inside_since if inside_since is not None else k * delta) \
                if ok else None
            if inside_since is not None and k * delta - inside_since >= cap.dwell - 1e-9:
                break
            if not gt.valid and bool(np.any(plant.at_edge)):
                break
        if k + 1 < ticks:
            # times from this tick's start: a delay within one period and no driver tick
            # give exactly (previous, delay), (this, delta - delay)
            sent = setup.command_delay
            at_kite.send(sent if setup.driver_tick <= 0.0 else driver_time(
                k * delta + sent, setup.driver_tick, setup.driver_phase) - k * delta, dec.roll)
            known.send(sent, dec.roll)
            try:   # the previous command stays on until the new one arrives
                at_kite.advance(plant.advance, delta)
                if estimator is not None:
                    known.advance(estimator.predict, delta)
            except PlantFailure as exc:   # the kite crashed: the run ends here (item 6)
                failure = str(exc)
                break
            previous = dec.roll
    arrays = {}
    for key, values in rows.items():
        dtype = object if key in ('law', 'reason') else float
        arrays[key] = np.array(values, dtype=dtype)
    meta = dict(scenario=scenario.name, controller=controller.name, seed=int(seed),
                start=(float(s0), float(d0), float(eta2_0)), lookahead=setup.lookahead,
                tether_length=tether, path_kind=scenario.path_kind,
                fidelity=pp.fidelity, at_edge=bool(np.any(plant.at_edge)),
                budget=setup.budget, sample_period=delta, failure=failure,
                slack=bool(np.any(getattr(plant, 'slack_seen', False))))
    return Trajectory(meta=meta, **arrays)


def start_parameters(setup, scenario, seed):
    """
    Return the plant node's parameters that fly ``scenario`` with ``seed`` (a dict).

    ``plant.initial_*`` of the scenario's start, ``plant.fidelity`` and ``plant.seed``:
    ``controller --params-file`` of them starts where ``evaluate`` starts (the
    figure-of-eight scenarios; the great circle is not the nodes' path: ValueError).
    """
    if scenario.path_kind != 'eight':
        raise ValueError(f'scenario {scenario.name!r} flies the {scenario.path_kind}, not '
                         "the nodes' path: no plant.initial_* give it")
    fidelity = setup.plant_fidelity if scenario.fidelity == PARAMETERS else scenario.fidelity
    if scenario.fidelity == PARAMETERS:
        p = setup.plant
        phi, beta, chi = p.initial_azimuth, p.initial_elevation, p.initial_heading
    else:
        path = cached_path(setup.path, setup.tether_length)
        phi, beta, chi = initial_state(path, *scenario.start(path, setup.lookahead))
    return {'plant.fidelity': fidelity, 'plant.initial_azimuth': float(phi),
            'plant.initial_elevation': float(beta), 'plant.initial_heading': float(chi),
            'plant.seed': int(seed)}


def start_file(setup, scenario, seed):
    """Return the partial parameter file (YAML text) of :func:`start_parameters`."""
    lines = [f'# kite_mpc: the start of evaluate scenario {scenario.name!r}, seed {seed}',
             '# (controller --params-file this over the --config files evaluate read)',
             '/**:', '  ros__parameters:', '    plant:']
    for name, value in start_parameters(setup, scenario, seed).items():
        lines.append(f"      {name.split('.', 1)[1]}: {value!r}")
    return '\n'.join(lines) + '\n'


def driver_time(t, tick, phase=0.0):
    """Return when a command sent at ``t`` [s] acts: the kite side's next tick (0: at t)."""
    if tick <= 0.0:
        return t
    return phase + math.ceil((t - phase) / tick - 1e-9) * tick


class _Held:
    """
    Commands in the order they act, each held until the next (zero-order hold).

    Times [s] are from the start of the span :meth:`advance` flies next.
    """

    def __init__(self):
        self.held, self.queue = 0.0, []

    def send(self, at, roll):
        """Queue ``roll`` [rad], acting ``at`` [s] after the next span's start."""
        self.queue.append((at, roll))

    def advance(self, step, span):
        """Call ``step(roll, duration)`` over the next ``span`` [s], the commands acting in it."""
        t = 0.0
        while self.queue and self.queue[0][0] < span - 1e-12:
            at, roll = self.queue.pop(0)
            if at > t + 1e-12:
                step(self.held, at - t)
                t = at
            self.held = roll
        if span - t > 1e-12:
            step(self.held, span - t)
        self.queue = [(at - span, roll) for at, roll in self.queue]


# ------------------------------------------------------------------ domain of attraction

@dataclass(frozen=True)
class DoaGrid:
    """The (d, eta) grid of the domain-of-attraction map over S (paper Fig. 4)."""

    d_values: tuple        # [m] initial cross-track distances
    eta_values: tuple      # [rad] initial angles eta from L1 to the velocity, in (-pi, pi]
    duration: float        # [s] a start not captured within this counts as not captured


def doa_grid(quick=False, size=None, duration=None):
    """
    Return the grid: 13 x 16 starts, 30 s each (5 x 4, 25 s with ``quick``), |d| <= 120 m.

    ``size`` = (number of d values, number of eta values) and ``duration`` [s]
    override the mode's.
    """
    nd, ne, t_max = (5, 4, 25.0) if quick else (13, 16, 30.0)
    if size is not None:
        nd, ne = (int(x) for x in size)
        if nd < 1 or ne < 1:
            raise ValueError('the domain-of-attraction grid needs at least 1 x 1 cells')
    d = np.linspace(-120.0, 120.0, nd) if nd > 1 else np.array([0.0])
    eta = -math.pi + (np.arange(ne) + 1) * (2.0 * math.pi / ne)   # (-pi, pi], includes pi
    return DoaGrid(tuple(float(x) for x in d), tuple(float(x) for x in eta),
                   float(t_max if duration is None else duration))


def doa_scenario(grid):
    """Return the Scenario the grid's runs use: the great circle, paper plant, from its top."""
    return Scenario('doa', 'domain of attraction: great circle, paper plant, start at the top',
                    'great_circle', 'paper', 0.0, 0.0, 0.0, grid.duration,
                    stop_on_capture=True)


def doa_starts(setup, grid):
    """Return [(i_eta, i_d, (s0, d0, eta2_0))] for every grid cell."""
    L0 = setup.lookahead
    out = []
    for i, eta in enumerate(grid.eta_values):
        for j, d in enumerate(grid.d_values):
            eta2 = math.atan2(math.sin(eta - math.atan(d / L0)), math.cos(eta - math.atan(d / L0)))
            out.append((i, j, (0.0, d, eta2)))
    return out


def env_jobs():
    """Return the default number of worker processes: min(2, CPUs)."""
    return max(1, min(2, os.cpu_count() or 1))
