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

Each case flies K_GL for ``--flight`` s, then ``--excitation`` s of roll steps
(5 deg, the ``excite`` manoeuvre) on the plant with the case's kite and actuator
(kite_mpc.flightlog.simflight), writes the bag, runs the identification without the
sweep and prints each value against the truth: the dead time (plant.actuator_dead_time;
on the realistic plant the simulated command delay), the roll lag
(plant.roll_time_constant), the turn-rate gain (1/2 rho A C_L / m with the dynamic
plant's mass of kite + half tether), the gravity term and the white noise.
"""

import argparse
from dataclasses import replace
import os
import tempfile
import time

from kite_mpc.evaluation.scenarios import default_config_file
from kite_mpc.flightlog import identify as idf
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


def truth(values, plant_params):
    """Return the known values of a case: dead time, lag, gain, noise."""
    kite = params.kite_params(values)
    if plant_params.fidelity == 'dynamic':
        from kite_mpc.dynamic_plant import DynamicPlant
        p = DynamicPlant(plant_params, kite)
        mass = p.mass
    else:
        mass = kite.mass
    gain = 0.5 * kite.air_density * kite.wing_area * kite.lift_coefficient / mass
    return dict(dead_time=getattr(plant_params, 'actuator_dead_time', 0.0),
                roll_lag=plant_params.roll_time_constant, turn_gain=gain,
                position_noise=plant_params.position_noise,
                velocity_noise=plant_params.velocity_noise)


def run_case(name, kite_changes, plant_changes, fidelity, seed, flight, excitation, folder,
             transport_delay, strict=True):
    """Fly, identify and return (truth, Identified, seconds)."""
    values = params.load_layered(default_config_file())
    values.update(kite_changes)
    plant = replace(params.plant_params(values), fidelity=fidelity, **plant_changes)
    known = truth(values, plant)
    if fidelity != 'dynamic':
        known['dead_time'] = transport_delay
    path = os.path.join(folder, f"{name.replace(' ', '_')}_{seed}.mcap")
    start = time.perf_counter()
    simulate_flight(path, values, plant, duration=flight + excitation, seed=seed,
                    excitation=ExcitationParams(start=flight, duration=excitation, seed=seed),
                    transport_delay=0.0 if fidelity == 'dynamic' else transport_delay)
    found = idf.identify(read_flight(path), values, sweep=False, strict=strict)
    return known, found, time.perf_counter() - start


def main(argv=None):
    """Run the cases; print one line per case and the worst error of each value."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--fidelity', default='dynamic', choices=('dynamic', 'realistic'))
    p.add_argument('--seeds', type=int, default=2)
    p.add_argument('--flight', type=float, default=60.0, help='[s] normal flight')
    p.add_argument('--excitation', type=float, default=20.0, help='[s] excitation')
    p.add_argument('--transport-delay', type=float, default=0.05,
                   help='[s] simulated command delay on the realistic plant')
    p.add_argument('--quick', action='store_true', help='first case, one seed')
    p.add_argument('--report-all', action='store_true',
                   help='print the values identify would refuse (interval too wide) too')
    args = p.parse_args(argv)
    cases = CASES[:1] if args.quick else CASES
    seeds = range(1 if args.quick else args.seeds)
    worst = {}
    folder = tempfile.mkdtemp(prefix='kite_mpc_identification_')
    print(f'{args.fidelity} plant, {args.flight:g} s flight + {args.excitation:g} s '
          'excitation; value identified (truth)')
    for name, kite_changes, plant_changes in cases:
        for seed in seeds:
            try:
                known, found, wall = run_case(name, kite_changes, plant_changes,
                                              args.fidelity, seed, args.flight,
                                              args.excitation, folder, args.transport_delay,
                                              not args.report_all)
            except FlightLogError as exc:
                print(f'{name:14s} seed {seed}: REFUSED: {exc}', flush=True)
                worst['refused'] = worst.get('refused', 0) + 1
                continue
            errors = {
                'dead_time_ms': 1e3 * (found.dead_time - known['dead_time']),
                'roll_lag_%': 100 * (found.roll_lag / known['roll_lag'] - 1),
                'turn_gain_%': 100 * (found.turn_gain / known['turn_gain'] - 1),
                'position_noise_%': 100 * (found.position_noise / known['position_noise'] - 1),
                'velocity_noise_%': 100 * (found.velocity_noise / known['velocity_noise'] - 1),
            }
            for k, v in errors.items():
                worst[k] = max(worst.get(k, 0.0), abs(v))
            print(f"{name:14s} seed {seed}: dead time {found.dead_time * 1e3:5.1f} ms "
                  f"({known['dead_time'] * 1e3:.0f}), lag {found.roll_lag:.3f} s "
                  f"({known['roll_lag']:.3f}), rate limit {found.rate_limit:g} rad/s, gain "
                  f"{found.turn_gain:.4f} 1/m ({known['turn_gain']:.4f}), G "
                  f"{found.gravity:.2f} m/s^2, noise {found.position_noise:.3f} m "
                  f"({known['position_noise']:g}), {found.velocity_noise:.3f} m/s "
                  f"({known['velocity_noise']:g}); R^2 {found.r2:.3f}; dead time interval "
                  f"{found.dead_time_interval[0] * 1e3:.0f}-"
                  f"{found.dead_time_interval[1] * 1e3:.0f} ms; {wall:.1f} s",
                  flush=True)
    print('worst |error|: ' + ', '.join(f'{k} {v:.1f}' for k, v in worst.items()))
    print('targets: dead_time_ms 20, roll_lag_% 25, turn_gain_% 15, noise_% 30')


if __name__ == '__main__':
    main()
