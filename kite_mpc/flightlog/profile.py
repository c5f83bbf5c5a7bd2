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
The profile ``identify`` writes: the law checked on the fitted model, the parameter file.

**The fitted model** (:func:`law_flight`): the package's kinematic plant (``realistic``)
with the fitted lag, rate limit, turn-rate gain (as its lift coefficient), gravity's turn
rate G and noise, the speed scaled to the log's, flown in ``evaluate``'s own closed loop
(:func:`kite_mpc.evaluation.scenarios.simulate`) with the flight's delay (latency + dead
time) from each sample to its command acting. **The law's check**
(:func:`law_check`): K_GL flown on it with the parameters the log was flown with (its lift
coefficient and L0) and with the fitted lift coefficient, for each L0 of the sweep; the
law's lift coefficient and L0 are written only where that flight shows the law no worse
than with the flown ones (the fallback is never detuned); the fitted gain goes to the
MPC's model on its own line. **The file** (:func:`parameter_file`): the partial parameter
file of ``config/realistic_kite.yaml``'s layout, each value with its quality.
"""

from dataclasses import dataclass, field, replace
import datetime
import math
from typing import Dict, List, Tuple

import numpy as np

from kite_mpc.plant import KitePlant

#: [m] look-ahead distances of the L0 sweep by default
LOOKAHEADS = (6.0, 8.0, 10.0, 12.0, 15.0, 20.0)


def separation_note(found):
    """Return what the file and identify say when the log cannot tell dead time from lag."""
    from kite_mpc.flightlog.fit import TRADE_OFF_CORRELATION
    lo, hi = found.delay_interval
    why = ('dead time and lag trade off on this flight (one longer, the other shorter '
           f'predicts it as well; correlation {found.correlation:+.2f})'
           if found.correlation <= TRADE_OFF_CORRELATION else
           'dead time and lag are not identifiable alone from this flight')
    return (f'{why}: written, the pair that predicts it best (dead time + lag {lo:.3f}-'
            f'{hi:.3f} s); fly `excite` with excitation.kind: rate (or steps) to separate '
            'them')


def fly_law(values, found, lookaheads, law_lift=None, duration=40.0, seeds=(0, 1),
            speed=None):
    """
    Return [(L0, steady RMS d)] of K_GL flown on the fitted model for each L0.

    Each flight is the evaluation's own closed loop (:func:`law_flight`); the steady RMS
    of the true cross-track distance after capture (inf: never captured), the mean over
    ``seeds``.
    """
    from kite_mpc.evaluation.metrics import capture_time, CaptureParams, rms, steady_state
    out = []
    for L0 in lookaheads:
        results = []
        for seed in seeds:
            tr = law_flight(values, found, L0, law_lift, seed, duration, speed)
            t_c = capture_time(tr.time, tr.d_true, tr.eta2_true, CaptureParams())
            results.append(rms(steady_state(tr.time, tr.d_true, t_c, 5.0))
                           if math.isfinite(t_c) else math.inf)
        out.append((float(L0), float(np.mean(results))))
    return out


def loop_delay(found):
    """Return the state-to-roll delay [s] of the flight: latency (if logged) + dead time."""
    latency = found.latency if math.isfinite(found.latency) else 0.0
    return float(found.dead_time + latency)


def law_flight(values, found, lookahead, law_lift=None, seed=0, duration=40.0, speed=None):
    """
    Return the Trajectory of K_GL with L0 ``lookahead`` flown on the fitted model.

    The fitted model: the package's kinematic plant (``realistic``: wind-window speed
    scaled to the log's median ``speed``, gusts of the file) with the fitted lag and rate
    limit, the lift coefficient that gives the fitted K, gravity's turn rate G
    (:class:`GravityPlant`) and the fitted noise. The loop is ``evaluate``'s own
    (:func:`kite_mpc.evaluation.scenarios.simulate`: the output stage, the estimator if
    configured, the command of each tick acting :func:`loop_delay` s after its sample
    and held until the next). The law uses ``law_lift`` (None: the fitted lift
    coefficient); it starts 5 m beside the path at its start, parallel to it.
    """
    from kite_mpc.evaluation import scenarios as sc
    from kite_mpc.evaluation.controllers import GuidanceController
    from kite_mpc.nodes import parameters as params
    from kite_mpc.speed_profile import wind_window
    kite = fitted_kite(params.kite_params(values), found.turn_gain)
    law_kite = kite if law_lift is None else replace(kite, lift_coefficient=float(law_lift))
    radius = float(values['kite.tether_length'])
    path_params = params.path_params(values)
    path = sc.cached_path(path_params, radius)
    base = replace(params.plant_params(values), fidelity='realistic', tether_length=radius,
                   roll_time_constant=found.roll_lag, position_noise=found.position_noise,
                   velocity_noise=found.velocity_noise)
    if speed is not None:
        window = float(wind_window(path.center_azimuth if hasattr(path, 'center_azimuth')
                                   else 0.0, values['path.center_elevation'],
                                   base.reel_out_factor))
        base = replace(base, wind_speed=speed / (base.glide_ratio * max(window, 0.05)))
    estimator = replace(params.estimator_params(values), roll_time_constant=found.roll_lag,
                        dead_time=found.dead_time)
    setup = sc.Setup(
        kite=law_kite, tether_length=radius, path=path_params,
        guidance=replace(params.guidance_params(values), lookahead=float(lookahead)),
        plant=replace(base, fidelity='paper'), realistic=base, mpc=None,
        sample_period=float(values['mpc.sample_period']), command_delay=loop_delay(found),
        estimator=estimator, envelope=params.envelope_params(values))
    scenario = sc.Scenario('law_check', 'K_GL on the fitted model', 'eight', 'realistic',
                           0.0, 5.0, 0.0, float(duration))

    def fitted_model(plant_params, _law_kite):
        return GravityPlant(plant_params, kite, found.gravity, found.rate_limit)
    return sc.simulate(setup, scenario, GuidanceController(), seed=int(seed),
                       plant_factory=fitted_model)


def fitted_kite(kite, turn_gain):
    """Return ``kite`` with the lift coefficient that gives F_lift / (m v^2) = turn_gain."""
    c_l = 2.0 * kite.mass * turn_gain / (kite.air_density * kite.wing_area)
    return replace(kite, lift_coefficient=float(c_l))


class GravityPlant(KitePlant):
    """The kinematic plant with gravity's turn rate G cos(beta) sin(chi) / v and a rate limit."""

    def __init__(self, params, kite, gravity, rate_limit=math.inf):
        """Build the plant; ``gravity`` [m/s^2] is G, ``rate_limit`` [rad/s] the roll's."""
        self.gravity = float(gravity)
        self.rate_limit = float(rate_limit)
        super().__init__(params, kite)

    def _derivative(self, x, command, gust):
        dx = super()._derivative(x, command, gust)
        beta = np.clip(x[..., 1], self.params.min_elevation, self.params.max_elevation)
        v = self.speed_at(x[..., 0], beta, gust)
        dx[..., 2] = dx[..., 2] + self.gravity * np.cos(beta) * np.sin(x[..., 2]) / v
        dx[..., 3] = np.clip(dx[..., 3], -self.rate_limit, self.rate_limit)
        return dx


@dataclass
class LawCheck:
    """K_GL on the fitted model: flown parameters against fitted ones (steady RMS d [m])."""

    flown_lift: float                 # [-] the log's kite.lift_coefficient
    flown_lookahead: float            # [m] the log's guidance.lookahead
    flown: float                      # [m] K_GL with both
    fitted_lift: float                # [-] from the fitted turn-rate gain
    sweep_flown_lift: List[Tuple[float, float]] = field(default_factory=list)
    sweep_fitted_lift: List[Tuple[float, float]] = field(default_factory=list)
    lift: float = math.nan            # [-] what the law gets (nan: keep the flown)
    lookahead: float = math.nan       # [m] what the law gets (nan: keep the flown)
    best: float = math.nan            # [m] K_GL with lift and lookahead


def with_margin(sweep, flown_l0):
    """
    Return the (L0, d) of a sweep that keep a stability margin on the fitted model.

    An L0 counts only where the next shorter L0 of the sweep also captured: the shortest
    L0 that captures sits at the fitted model's edge, and a kite that is not the model
    (a heavier response, a longer delay) falls off it (on the dynamic plant L0 8 m, best on
    its fitted model, never captured in 3 of 5 seeds). The flown L0 always counts.
    """
    out = []
    for k, (L0, d) in enumerate(sweep):
        margin = k > 0 and math.isfinite(sweep[k - 1][1])
        if math.isfinite(d) and (margin or L0 == flown_l0):
            out.append((L0, d))
    return out


def law_check(values, found, lookaheads, speed=None, **flight):
    """
    Return the LawCheck: the law's lift coefficient and L0 no worse than the flown ones.

    K_GL on the fitted model for each L0 of ``lookaheads`` and the flown L0, with the
    flown and with the fitted lift coefficient; the best pair with a stability margin
    (:func:`with_margin`) wins, the flown pair on a tie. ``lift``/``lookahead`` stay nan
    where the flown value wins.
    """
    from kite_mpc.nodes import parameters as params
    flown_lift = float(values['kite.lift_coefficient'])
    flown_l0 = float(values['guidance.lookahead'])
    fitted = fitted_kite(params.kite_params(values), found.turn_gain).lift_coefficient
    grid = sorted(set(float(x) for x in lookaheads) | {flown_l0})
    by_flown = fly_law(values, found, grid, flown_lift, speed=speed, **flight)
    by_fitted = fly_law(values, found, grid, None, speed=speed, **flight)
    return decide(flown_lift, flown_l0, float(fitted), by_flown, by_fitted)


def decide(flown_lift, flown_l0, fitted_lift, by_flown, by_fitted):
    """
    Return the LawCheck of two sweeps [(L0, steady RMS d)] (flown and fitted C_L).

    The best (L0, C_L) with a stability margin (:func:`with_margin`) wins where it flies
    better than the flown pair; on a tie the flown lift coefficient, then the shorter L0.
    """
    flown = dict(by_flown)[flown_l0]
    check = LawCheck(flown_lift=flown_lift, flown_lookahead=flown_l0, flown=flown,
                     fitted_lift=fitted_lift, sweep_flown_lift=by_flown,
                     sweep_fitted_lift=by_fitted, best=flown)
    candidates = [(d, 1, L0, flown_lift) for L0, d in with_margin(by_flown, flown_l0)] + \
        [(d, 2, L0, fitted_lift) for L0, d in with_margin(by_fitted, flown_l0)]
    if not candidates:                 # nothing captures on the fitted model: keep both
        return check
    d, _, L0, lift = min(candidates)   # on a tie the flown lift coefficient
    if d < flown:
        check.best = d
        check.lookahead = L0 if L0 != flown_l0 else math.nan
        check.lift = lift if lift != flown_lift else math.nan
    return check


def _actuator_entries(found, lag_name, gravity_note):
    """Return the lag, dead-time and gravity entries of one model (estimator, mpc)."""
    td, lag = found.dead_time_interval, found.roll_lag_interval
    alone = '' if found.separable else '; not identifiable alone: see the note at the top'
    return [(lag_name, round(found.roll_lag, 4),
             f'[s] roll lag, 95 % interval {lag[0]:.3f}-{lag[1]:.3f} s' + alone),
            ('dead_time', round(found.dead_time, 4),
             f'[s] actuator dead time, 95 % interval {td[0] * 1e3:.0f}-{td[1] * 1e3:.0f} ms'
             + alone),
            ('gravity', round(max(found.gravity, 0.0), 3),
             f'[m/s^2] {gravity_note}, +- {found.gravity_se:.2f} (1 sigma)')]


def _rate_entries(found):
    """Return the kite's rate-limit entries, or the note that the log cannot give it."""
    lo, hi = found.rate_limit_interval
    if not math.isfinite(found.rate_limit):
        return [('roll_rate_max', None,
                 'not identifiable: the log never drives the actuator into its rate limit '
                 f'(no limit fits as well; 95 % interval {lo:.2f} rad/s-none); fly '
                 '`excite` with excitation.kind: rate')]
    return [('roll_rate_max', round(found.rate_limit, 3),
             f'[rad/s] actuator rate limit, 95 % interval {lo:.2f}-{hi:.2f} rad/s; binds '
             f'{100 * found.saturation:.1f} % of the flight')]


def _law_entries(found, kite):
    """Return the law's L0 and lift coefficient where the check found them no worse."""
    c = found.law
    if c is None:
        return [], []
    per = '; '.join(f'C_L {lift:.3f}: ' + ', '.join(f'{L0:g}: {d:.2f}' for L0, d in sweep)
                    for lift, sweep in ((c.flown_lift, c.sweep_flown_lift),
                                        (c.fitted_lift, c.sweep_fitted_lift)))
    head = (f'K_GL on the fitted model, steady RMS d [m] per L0 ({per}); flown C_L '
            f'{c.flown_lift:g}, L0 {c.flown_lookahead:g}: {c.flown:.2f} m')
    guidance = [('lookahead', float(c.lookahead),
                 f'[m] {head}; this L0: {c.best:.2f} m')] if math.isfinite(c.lookahead) \
        else [('lookahead', None, f'kept {c.flown_lookahead:g} m (no L0 better): {head}')]
    kite_lines = [('lift_coefficient', round(c.lift, 4),
                   '[-] the fitted one: the law flies no worse with it')] \
        if math.isfinite(c.lift) else [('lift_coefficient', None, (
            f'kept {c.flown_lift:g}: the law flies worse with the fitted '
            f'{kite.lift_coefficient:.4f} (see guidance.lookahead)'))]
    return guidance, kite_lines


def parameter_file(found, values, source):
    """Return the partial parameter file (YAML text) of ``found``, quality in comments."""
    from kite_mpc.nodes import parameters as params
    kite = fitted_kite(params.kite_params(values), found.turn_gain)
    rel = found.turn_gain_se / abs(found.turn_gain) if found.turn_gain else math.inf
    delay = found.dead_time + (found.latency if math.isfinite(found.latency) else 0.0)
    noise_rel = 1.0 / math.sqrt(max(found.noise_samples / 2, 1))
    # no 95 % interval of K here: over the (dead time, lag) region it is a few % wide and
    # held neither reference of the benchmark (K(v_med), 1/2 rho A C_L / m, 20-25 % apart
    # on the dynamic plant) in 23 of 24 flights: the model's bias dominates
    gain = (f'[-] from the turn-rate gain K = F_lift / (m v^2) = {found.turn_gain:.4f} '
            f'1/m +- {100 * rel:.1f} % (1 sigma at the dead time and lag; model bias up to '
            f'20 %, docs/flight-logs.md; R^2 {found.r2:.3f}) with mass '
            f'{kite.mass:g} kg, area {kite.wing_area:g} m^2, rho {kite.air_density:g}')
    law_guidance, law_kite = _law_entries(found, kite)
    if found.law is None:   # no check flown: the fitted value, as before
        law_kite = [('lift_coefficient', round(kite.lift_coefficient, 4), gain)]
    latency = (f'[s] latency {found.latency * 1e3:.1f} ms + dead time '
               f'{found.dead_time * 1e3:.1f} ms (delay compensation'
               if math.isfinite(found.latency) else
               '[s] dead time (the log has no tick latency; delay compensation')
    entries: Dict[str, List[Tuple[str, object, str]]] = {
        'kite': law_kite + _rate_entries(found),
        'guidance': law_guidance + [('command_delay', round(delay, 4),
                                     latency + ' of K_GL alone)')],
        'estimator': [
            ('position_noise', round(found.position_noise, 4),
             f'[m] white part per axis, +- {100 * noise_rel:.1f} % from '
             f'{found.noise_samples} residuals'),
            ('velocity_noise', round(found.velocity_noise, 4),
             f'[m/s] white part per axis, +- {100 * noise_rel:.1f} %'),
        ] + _actuator_entries(found, 'roll_time_constant', 'gravity term G of the turn rate'),
        'mpc': _actuator_entries(found, 'roll_lag', 'gravity term G') + [
            ('lift_coefficient', round(kite.lift_coefficient, 4),
             gain + "; the OCP's own, apart from the law's")],
    }
    # one owner per delay (docs/design.md, "Who predicts over the delays"): the MPC's x0
    # is predicted from the state's stamp over latency + dead time, once (the guidance
    # message's state is not predicted); the filter keeps the actuator's dead time alone
    td = found.dead_time_interval
    entries['mpc'] = [('dead_time', round(delay, 4), latency + f' of the MPC\'s x0; the dead '
                       f'time\'s 95 % interval {td[0] * 1e3:.0f}-{td[1] * 1e3:.0f} ms)')
                      if name == 'dead_time' else (name, value, comment)
                      for name, value, comment in entries['mpc']]
    if math.isfinite(found.rate_limit):
        entries['mpc'].append(('rate_limit', True, '[-] kite.roll_rate_max in the OCP'))
    today = datetime.date.today().isoformat()
    lines = [f'# kite_mpc: identified by `identify {source}` on {today}',
             f'# from {found.duration:.1f} s of flight, {found.commands} roll commands, '
             f'excitation {math.degrees(found.excitation):.1f} deg (5-95 %)',
             f'# turn-rate bias b = {found.bias:+.4f} rad/s (not a parameter)',
             '# a partial parameter file: load it over config/kite_mpc.yaml (--params-file)']
    if not found.separable:
        lines.append(f'# {separation_note(found)}')
    if not math.isfinite(found.rate_limit):
        lines.append('# the rate limit is not identifiable from this flight (see '
                     'kite.roll_rate_max)')
    lines += ['/**:', '  ros__parameters:']
    for group, items in entries.items():
        lines.extend(_group_lines(group, items, params.SPEC_BY_NAME))
    return '\n'.join(lines) + '\n'


def _group_lines(group, items, known):
    """
    Return the lines of one group: ``group:`` with its values, each with its comment.

    A value that is None (kept) or no parameter in ``known`` is a comment. A group with
    no value written is no key at all (``kite:`` with only comments below would be YAML's
    null, which no parameter loader takes): its header is a comment too.
    """
    body = []
    for name, value, comment in items:
        text = f'{name}: {value!r}'
        if value is None:
            body.append(f'      # {name}: {comment}')
        elif f'{group}.{name}' not in known:   # not a parameter here
            body.append(f'      # {text:<28} # {comment} (no such parameter here)')
        else:
            body.append(f'      {text:<30} # {comment}')
    written = any(not line.lstrip().startswith('#') for line in body)
    head = f'    {group}:' if written else f'    # {group}: (nothing written)'
    return [head] + body
