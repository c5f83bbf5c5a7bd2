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
How well ``identify`` recovers known kites: simulated flights on a plant, fitted, compared.

    python benchmarks/identification.py [--fidelity dynamic] [--seeds 2] [--quick]
    python benchmarks/identification.py --kites actuators --kind rate --amplitude 10

Each case flies K_GL for ``--flight`` s, then ``--excitation`` s of roll steps
(5 deg, the ``excite`` manoeuvre) on the plant with the case's kite and actuator
(kite_mpc.flightlog.simflight), writes the bag, runs the identification without the
sweep and prints each value against the truth: the dead time (plant.actuator_dead_time;
on the realistic plant the simulated command delay), the roll lag
(plant.roll_time_constant), the turn-rate gain, the gravity term and the white noise.
The gain is judged against its flight equivalent (``turn_gain_equivalent``: identify's
turn-rate model fitted to the true heading on the true roll); on the dynamic plant the lift
goes with the apparent wind, and 1/2 rho A C_L / m (mass of kite + a third of the tether)
and the plant's own gain at the median speed K(v_med) (``flown_gain``) are printed beside it.
``--kites actuators``: kites whose actuator is not the package plant's
(:mod:`kite_mpc.flightlog.actuators`: a second-order servo, a slew-limited command, a
smooth rate-limited integrator, each sampled by a 40 Hz driver) beside the dynamic plant's
own with other dead times, lags and rate limits; the rate limit against its truth too
(or "not identifiable"). The truth of the servo and the integrator (not in identify's
model class) is their flight equivalent (``flight_equivalent``: the dead time, lag and
hard limit whose roll is closest to the actuator's true roll on the flight's own
commands); their small-signal step-response equivalent (``ActuatorModel.equivalent``)
is printed beside it.
"""
import math

import argparse
from dataclasses import replace
import os
import tempfile
import time

from kite_mpc.evaluation.scenarios import default_config_file
from kite_mpc.flightlog import identify as idf
from kite_mpc.flightlog.actuators import ActuatorModel, flight_equivalent
from kite_mpc.flightlog.actuators import turn_gain_equivalent
from kite_mpc.flightlog.fit import flight_data
from kite_mpc.flightlog.excitation import ExcitationParams
from kite_mpc.flightlog.log import FlightLogError, read_flight
from kite_mpc.flightlog.simflight import simulate_flight
from kite_mpc.nodes import parameters as params

#: (name, kite.* changes, plant.* changes)
CASES = (
    ('shipped', {}, {}),
    ('light 15 kg', {'kite.mass': 15.0}, {}),
    ('heavy 30 kg', {'kite.mass': 30.0}, {}),
    ('slow actuator', {}, {'actuator_dead_time': 0.1, 'roll_time_constant': 0.4}),
    ('fast actuator', {}, {'actuator_dead_time': 0.02, 'roll_time_constant': 0.15}),
    ('noisy sensor', {}, {'position_noise': 0.6, 'velocity_noise': 0.5}),
)

#: (name, kite.* changes, plant.* changes, ActuatorModel or None: the plant's own)
ACTUATOR_CASES = (
    ('dynamic 50ms/0.25s/0.7', {}, {}, None),
    ('dynamic 100ms/0.4s/0.4', {}, {'actuator_dead_time': 0.1, 'roll_time_constant': 0.4,
                                    'actuator_rate_limit': 0.4}, None),
    ('dynamic 20ms/0.15s/1.2', {}, {'actuator_dead_time': 0.02, 'roll_time_constant': 0.15,
                                    'actuator_rate_limit': 1.2}, None),
    ('servo 2nd order', {}, {}, ActuatorModel('servo', dead_time=0.03, lag=0.1, damping=0.8,
                                              rate_limit=0.8, tick=0.025)),
    ('slew + lag', {}, {}, ActuatorModel('slew', dead_time=0.06, lag=0.3, rate_limit=0.5,
                                         tick=0.025, tick_phase=0.01)),
    ('integrator 15kg', {'kite.mass': 15.0}, {}, ActuatorModel(
        'integrator', dead_time=0.04, lag=0.25, rate_limit=0.7, tick=0.025)),
)


def truth(values, plant_params, actuator=None):
    """Return the known values of a case: dead time, lag, gain, noise."""
    kite = params.kite_params(values)
    if plant_params.fidelity == 'dynamic':
        from kite_mpc.dynamic_plant import DynamicPlant
        p = DynamicPlant(plant_params, kite)
        mass = p.mass
    else:
        mass = kite.mass
    gain = 0.5 * kite.air_density * kite.wing_area * kite.lift_coefficient / mass
    dead_time = getattr(plant_params, 'actuator_dead_time', 0.0)
    lag, rate = plant_params.roll_time_constant, plant_params.actuator_rate_limit
    if actuator is not None:
        (dead_time, lag), rate = actuator.equivalent(), actuator.rate_limit
    return dict(dead_time=dead_time, roll_lag=lag, rate_limit=rate, turn_gain=gain,
                position_noise=plant_params.position_noise,
                velocity_noise=plant_params.velocity_noise)


def flown_gain(flight, values, plant_params):
    """
    Return the dynamic plant's own turn-rate gain at the flight's median speed [1/m].

    From the true states of the bag (gusts left out): the lateral acceleration per
    sin(roll) over v^2, ``K_inst = k_lift v_a^2 (-a_n v_n - a_e v_e) / (a_t m v^3)`` (the
    roll's term of (D4) across the velocity), fitted as ``K + K' (v - v_median)`` like
    identify's K(v): K is what eq. (1) has at the median speed. nan off the dynamic plant.
    """
    import numpy as np
    from kite_mpc.dynamic_plant import DynamicPlant
    if plant_params.fidelity != 'dynamic':
        return math.nan
    tr = flight.true_states
    p = DynamicPlant(replace(plant_params, tether_length=values['kite.tether_length']),
                     params.kite_params(values))
    names = ('azimuth', 'elevation', 'heading', 'speed')
    phi, beta, chi, v = (np.asarray(tr[k]) for k in names)
    ok = v > 3.0
    phi, beta, chi, v = phi[ok], beta[ok], chi[ok], v[ok]
    ve, vn = v * np.sin(chi), v * np.cos(chi)
    w = np.array([p.wind_at(b) for b in beta])
    a_e = -w * np.sin(phi) - ve
    a_n = -w * np.sin(beta) * np.cos(phi) - vn
    a_r = w * np.cos(beta) * np.cos(phi) - p.reel_out_speed
    a_t = np.hypot(a_e, a_n)
    va = np.hypot(a_t, a_r)
    k = p._k_lift * va ** 2 * (-a_n * vn - a_e * ve) / (a_t * p.mass * v ** 3)
    x = np.column_stack([np.ones_like(v), v - np.median(v)])
    return float(np.linalg.lstsq(x, k, rcond=None)[0][0])


def _on_identify_clock(flight):
    """Return (true states, their times from the first command, the samples from then on)."""
    tr = flight.true_states
    t = tr.time - float(flight.commands.time[0])     # the clock of identify's FlightData
    return tr, t, t >= 0.0


def equivalent_gain(flight, radius):
    """Return the flight equivalent of the turn-rate gain [1/m] (the bag's true states)."""
    import numpy as np
    tr, t, keep = _on_identify_clock(flight)
    keep &= np.asarray(tr['speed']) > 3.0
    return turn_gain_equivalent(t[keep], tr['elevation'][keep], np.unwrap(tr['heading'][keep]),
                                tr['speed'][keep], tr['roll'][keep], radius)


def run_case(name, kite_changes, plant_changes, fidelity, seed, flight, excitation, folder,
             transport_delay, strict=True, actuator=None, kind='steps', amplitude=5.0):
    """Fly, identify and return (truth, Identified, seconds)."""
    values = params.load_layered(default_config_file())
    values.update(kite_changes)
    plant = replace(params.plant_params(values), fidelity=fidelity, **plant_changes)
    known = truth(values, plant, actuator)
    if fidelity != 'dynamic':
        known['dead_time'] = transport_delay
    path = os.path.join(folder, f"{name.replace(' ', '_').replace('/', '_')}_{seed}.mcap")
    start = time.perf_counter()
    manoeuvre = ExcitationParams(start=flight, duration=excitation, seed=seed, kind=kind,
                                 amplitude=math.radians(amplitude)) if excitation > 0 else None
    simulate_flight(path, values, plant, duration=flight + excitation, seed=seed,
                    excitation=manoeuvre,
                    transport_delay=0.0 if fidelity == 'dynamic' else transport_delay,
                    actuator=actuator)
    flight = read_flight(path)
    found = idf.identify(flight, values, sweep=False, strict=strict)
    known['flown_gain'] = flown_gain(flight, values, plant)
    known['equivalent_gain'] = equivalent_gain(flight, values['kite.tether_length'])
    if actuator is not None and actuator.kind in ('servo', 'integrator'):
        known['step_equivalent'] = (known['dead_time'], known['roll_lag'])
        data = flight_data(flight, values['kite.tether_length'])
        tr, t, keep = _on_identify_clock(flight)
        td, lag, rate, _ = flight_equivalent(data.cmd_t, data.cmd_u, t[keep],
                                             tr['roll'][keep])
        known.update(dead_time=td, roll_lag=lag, rate_limit=rate)
    return known, found, time.perf_counter() - start


def main(argv=None):
    """Run the cases; print one line per case and the worst error of each value."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--fidelity', default='dynamic', choices=('dynamic', 'realistic'))
    p.add_argument('--seeds', type=int, default=2)
    p.add_argument('--flight', type=float, default=60.0, help='[s] normal flight')
    p.add_argument('--excitation', type=float, default=20.0,
                   help='[s] excitation (0: a K_GL-only flight)')
    p.add_argument('--transport-delay', type=float, default=0.05,
                   help='[s] simulated command delay on the realistic plant')
    p.add_argument('--quick', action='store_true', help='first case, one seed')
    p.add_argument('--kites', default='masses', choices=('masses', 'actuators'),
                   help='masses: the dynamic plant with other masses, actuators, noise; '
                        'actuators: kites with other actuators (ACTUATOR_CASES)')
    p.add_argument('--kind', default='steps', choices=('steps', 'rate', 'chirp'),
                   help='the excitation manoeuvre (rate: into the rate limit)')
    p.add_argument('--amplitude', type=float, default=5.0, help='[deg] of the excitation')
    p.add_argument('--report-all', action='store_true',
                   help='print the values identify would refuse (interval too wide) too')
    args = p.parse_args(argv)
    cases = [c + (None,) for c in CASES] if args.kites == 'masses' else list(ACTUATOR_CASES)
    cases = cases[:1] if args.quick else cases
    seeds = range(1 if args.quick else args.seeds)
    worst = {}
    folder = tempfile.mkdtemp(prefix='kite_mpc_identification_')
    print(f'{args.fidelity} plant, {args.flight:g} s flight + {args.excitation:g} s '
          'excitation; value identified (truth)')
    passed, coverage, declared, other = 0, {}, {}, {}
    for name, kite_changes, plant_changes, actuator in cases:
        for seed in seeds:
            try:
                known, found, wall = run_case(name, kite_changes, plant_changes,
                                              args.fidelity, seed, args.flight,
                                              args.excitation, folder, args.transport_delay,
                                              not args.report_all, actuator, args.kind,
                                              args.amplitude)
            except FlightLogError as exc:
                print(f'{name:14s} seed {seed}: REFUSED: {exc}', flush=True)
                worst['refused'] = worst.get('refused', 0) + 1
                continue
            errors = {
                'dead_time_ms': 1e3 * (found.dead_time - known['dead_time']),
                'roll_lag_%': 100 * (found.roll_lag / known['roll_lag'] - 1),
                'turn_gain_%': 100 * (found.turn_gain / known['turn_gain'] - 1),
                'flown_gain_%': 100 * (found.turn_gain / known['flown_gain'] - 1),
                'equivalent_gain_%': 100 * (found.turn_gain / known['equivalent_gain'] - 1),
                'position_noise_%': 100 * (found.position_noise / known['position_noise'] - 1),
                'velocity_noise_%': 100 * (found.velocity_noise / known['velocity_noise'] - 1),
                'rate_limit_%': 100 * (found.rate_limit / known['rate_limit'] - 1),
            }
            gain = 'equivalent_gain_%'
            limits = {'dead_time_ms': 20, 'roll_lag_%': 25, gain: 15,
                      'position_noise_%': 30, 'velocity_noise_%': 30, 'rate_limit_%': 30}
            if not math.isfinite(found.rate_limit):   # "not identifiable": said, not judged
                del limits['rate_limit_%']
                errors['rate_limit_%'] = math.nan
            if not found.separable:   # dead time and lag "not identifiable alone": said
                del limits['dead_time_ms'], limits['roll_lag_%']
                declared['dead time + lag'] = declared.get('dead time + lag', 0) + 1
            k_lo, k_hi = found.turn_gain_interval    # identify declares no gain: judged
            ok = all(abs(errors[k]) <= v for k, v in limits.items())
            passed += ok
            # the 95 % intervals the file writes: do they hold the truth?
            held = {'dead time': _holds(found.dead_time_interval, known['dead_time']),
                    'lag': _holds(found.roll_lag_interval, known['roll_lag'])}
            if math.isfinite(found.rate_limit):
                held['rate limit'] = _holds(found.rate_limit_interval, known['rate_limit'])
            held['gain'] = _holds(found.turn_gain_interval, known['equivalent_gain'])
            # beside it, not counted: the two other references of the gain
            beside = {'gain rho A C_L/2m': _holds(found.turn_gain_interval, known['turn_gain'])}
            if math.isfinite(known['flown_gain']):
                beside['gain K(v_med)'] = _holds(found.turn_gain_interval, known['flown_gain'])
            for k, v in beside.items():
                other.setdefault(k, []).append(v)
            for k, v in held.items():
                coverage.setdefault(k, []).append(v)
            for k, v in errors.items():
                if math.isfinite(v):
                    worst[k] = max(worst.get(k, 0.0), abs(v))
            print(f"{name:14s} seed {seed}: dead time {found.dead_time * 1e3:5.1f} ms "
                  f"({known['dead_time'] * 1e3:.0f}), lag {found.roll_lag:.3f} s "
                  f"({known['roll_lag']:.3f}"
                  + (' on the flight, step response %.0f ms, %.3f s'
                     % (known['step_equivalent'][0] * 1e3, known['step_equivalent'][1])
                     if 'step_equivalent' in known else '')
                  + f"), rate limit {found.rate_limit:.3f} "
                  f"[{found.rate_limit_interval[0]:.2f}-{found.rate_limit_interval[1]:.2f}] "
                  f"({known['rate_limit']:g}) rad/s"
                  f"{' on the command' if found.rate_on_command else ''}, gain "
                  f"{found.turn_gain:.4f} 1/m (flight equivalent "
                  f"{known['equivalent_gain']:.4f}; 1/2 rho A C_L/m {known['turn_gain']:.4f}; "
                  f"K(v_med) {known['flown_gain']:.4f}), G "
                  f"{found.gravity:.2f} m/s^2, noise {found.position_noise:.3f} m "
                  f"({known['position_noise']:g}), {found.velocity_noise:.3f} m/s "
                  f"({known['velocity_noise']:g}); R^2 {found.r2:.3f}; dead time interval "
                  f"{found.dead_time_interval[0] * 1e3:.0f}-"
                  f"{found.dead_time_interval[1] * 1e3:.0f} ms, lag interval "
                  f"{found.roll_lag_interval[0]:.3f}-{found.roll_lag_interval[1]:.3f} s, "
                  f"gain interval {k_lo:.4f}-{k_hi:.4f} 1/m"
                  f"{' (truth outside: ' + ', '.join(k for k, v in held.items() if not v) + ')' if not all(held.values()) else ''}; "  # noqa: E501
                  f"{'' if found.separable else 'NOT SEPARABLE (corr %+.2f); ' % found.correlation}"
                  f"{'all targets' if ok else 'MISSED'}"
                  f"{'' if math.isfinite(found.rate_limit) else ' (rate limit not identifiable)'}"
                  f"; {wall:.1f} s",
                  flush=True)
    print('worst |error|: ' + ', '.join(f'{k} {v:.1f}' for k, v in worst.items()))
    print('targets: dead_time_ms 20, roll_lag_% 25, gain 15 % of its flight equivalent, noise_% 30, '
          f'rate_limit_% 30; all met (or declared not identifiable) in {passed} of '
          f'{len(cases) * len(seeds)}')
    every = [v for vs in coverage.values() for v in vs]
    if every:
        print(f'95 % intervals holding the truth: {sum(every)} of {len(every)} '
              f'({100 * sum(every) / len(every):.0f} %; '
              + ', '.join(f'{k} {sum(v)}/{len(v)}' for k, v in coverage.items()) + ')')
    if other:
        print('beside (not counted), the gain\'s interval holding '
              + ', '.join(f'{k} {sum(v)}/{len(v)}' for k, v in other.items()))
    print('declared not identifiable alone: dead time and lag in '
          f"{declared.get('dead time + lag', 0)} of {len(cases) * len(seeds)}")


def _holds(interval, truth):
    """Return True if the 95 % interval (low, high) holds the truth."""
    lo, hi = interval
    return bool(lo <= truth <= hi)


if __name__ == '__main__':
    main()
