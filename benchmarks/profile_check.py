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
Does the profile detune the fallback? K_GL on the true kite, shipped against profile.

    python benchmarks/profile_check.py [--seeds 5] [--cases 0 3]

For each kite of ``identification.ACTUATOR_CASES``: fly 60 s of K_GL + 30 s of the rate
manoeuvre (seed 0), ``identify`` it with the law's check (the L0 sweep), then fly K_GL on
the *true* kite (the dynamic plant or the actuator kite) for ``--duration`` s and
``--seeds`` seeds with the shipped parameters and with the profile's law parameters
(``kite.lift_coefficient``, ``guidance.lookahead`` where written), and print the steady
RMS d (true state, capture + 5 s) of both, mean and spread.
"""

import argparse
from dataclasses import replace
import math
import os
import sys
import tempfile

import numpy as np

from kite_mpc.evaluation.metrics import capture_time, CaptureParams, rms, steady_state
from kite_mpc.evaluation.scenarios import cached_path, default_config_file
from kite_mpc.flightlog import identify as idf
from kite_mpc.flightlog.excitation import ExcitationParams
from kite_mpc.flightlog.log import read_flight
from kite_mpc.flightlog.simflight import simulate_flight
from kite_mpc.guidance import GuidanceLaw
from kite_mpc.nodes import parameters as params

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from identification import ACTUATOR_CASES  # noqa: E402


def steady_d(path, values):
    """Return the steady RMS d [m] of a flight bag, from its true states."""
    radius = values['kite.tether_length']
    law = GuidanceLaw(cached_path(params.path_params(values), radius),
                      params.kite_params(values), params.guidance_params(values), radius)
    tr = read_flight(path).true_states
    t = tr.time - tr.time[0]
    out = [law.compute(a, b, ad, bd) for a, b, ad, bd in zip(
        tr['azimuth'], tr['elevation'], tr['azimuth_rate'], tr['elevation_rate'])]
    d = [o.d if o.valid else math.nan for o in out]
    eta2 = [o.eta2 if o.valid else math.nan for o in out]
    t_c = capture_time(t, d, eta2, CaptureParams())
    return rms(steady_state(t, d, t_c, 5.0)) if math.isfinite(t_c) else math.inf


def main(argv=None):
    """Run the check; print one line per kite."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--seeds', type=int, default=5)
    p.add_argument('--duration', type=float, default=60.0)
    p.add_argument('--cases', type=int, nargs='*', default=list(range(len(ACTUATOR_CASES))))
    args = p.parse_args(argv)
    folder = tempfile.mkdtemp(prefix='kite_mpc_profile_check_')
    for i in args.cases:
        name, kite_changes, plant_changes, actuator = ACTUATOR_CASES[i]
        values = params.load_layered(default_config_file())
        values.update(kite_changes)
        plant = replace(params.plant_params(values), fidelity='dynamic', **plant_changes)
        log = os.path.join(folder, f'{i}_log.mcap')
        simulate_flight(log, values, plant, duration=90.0, seed=0, actuator=actuator,
                        excitation=ExcitationParams(start=60.0, duration=30.0, seed=0,
                                                    kind='rate',
                                                    amplitude=math.radians(10.0)))
        found = idf.identify(read_flight(log), values, strict=False)
        c = found.law
        profiled = dict(values)
        if math.isfinite(c.lift):
            profiled['kite.lift_coefficient'] = c.lift
        if math.isfinite(c.lookahead):
            profiled['guidance.lookahead'] = c.lookahead
        result = {}
        for label, law_values in (('shipped', values), ('profile', profiled)):
            ds = []
            for seed in range(1, args.seeds + 1):
                out = os.path.join(folder, f'{i}_{label}_{seed}.mcap')
                simulate_flight(out, values, plant, duration=args.duration, seed=seed,
                                actuator=actuator, law_values=law_values)
                ds.append(steady_d(out, values))
            result[label] = np.array(ds)
        s, q = result['shipped'], result['profile']
        print(f'{name:24s} profile C_L {profiled["kite.lift_coefficient"]:.3f} '
              f'({"fitted" if math.isfinite(c.lift) else "kept"}; fitted '
              f'{c.fitted_lift:.3f}), L0 {profiled["guidance.lookahead"]:g}; steady RMS d '
              f'shipped {s.mean():.2f} +- {s.std():.2f} m, profile {q.mean():.2f} +- '
              f'{q.std():.2f} m (ratio {q.mean() / s.mean():.2f}; per seed '
              + ', '.join(f'{a:.2f}/{b:.2f}' for a, b in zip(s, q)) + ')', flush=True)


if __name__ == '__main__':
    main()
