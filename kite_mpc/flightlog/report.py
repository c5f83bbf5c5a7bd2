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
``report``: the flight report of a bag or a per-tick CSV (what ``scripts/simulate.sh`` prints).

    ros2 run kite_mpc report FLIGHT.mcap [--out DIR] [--d-cap M --eta-cap DEG --dwell S]
    ros2 run kite_mpc report closed_loop.csv

Any bag of the package's topics (its ``recorder``, ``evaluate --save-runs``, or
``ros2 bag record -s mcap kite_state guidance roll_cmd mpc_decision ...``, in any
namespace), even one cut short by a kill. Prints ticks, MPC share, fallbacks by reason,
capture time, RMS d after capture and steady, roll-command rate, solve time and latency
(:mod:`kite_mpc.evaluation.run_report`, the same code as for the CSV, and the same
capture, steady window and roll-rate figures as ``evaluate``: metrics.tracking) and writes
the closed-loop figure ``DIR/<stem>.png``, its time axis from the first command. A bag of
the simulated plant carries ``kite_state_true``: the report then judges the true
cross-track d (the guidance law on the true state, the bag's recorded parameters over the
shipped YAML, or ``--params-file``), as ``evaluate`` judges ``d_true``, and says which d it
judged. A file that is neither, or a bag without ``mpc_decision`` ticks, exits with code 2
and says why.
"""

import argparse
import math
import sys

import numpy as np

from kite_mpc.evaluation import run_report
from kite_mpc.evaluation.metrics import CaptureParams
from kite_mpc.flightlog.log import FlightLogError, read_flight, require

EXIT_BAD_INPUT = 2


def true_track(flight, values):
    """
    Return (d, eta2, phi, beta) of the true state at each tick of ``flight``, or None.

    The guidance law (``values``: the parameter values the flight flew) on every
    ``kite_state_true`` in stamp order; each tick takes the true state of its own state's
    stamp (the plant stamps both alike), or the nearest within half a true-state period.
    None: no true state, or one that does not give the true d at every tick.
    """
    from kite_mpc.guidance import GuidanceLaw
    from kite_mpc.nodes import parameters as params
    from kite_mpc.path import make_path
    true, ticks = flight.true_states, flight.ticks
    if true is None or len(true) < 2 or ticks is None or not len(ticks):
        return None
    radius = values['kite.tether_length']
    kite = params.kite_params(values)
    law = GuidanceLaw(make_path(params.path_params(values), radius), kite,
                      params.guidance_params(values), radius)
    v = true.values
    phi, beta = v['azimuth'], v['elevation']
    phi_dot, beta_dot = v['azimuth_rate'], v['elevation_rate']
    # a true state without rates: from its heading and speed (on the sphere)
    missing = ~(np.isfinite(phi_dot) & np.isfinite(beta_dot))
    chi, speed = v['heading'], v['speed']
    with np.errstate(all='ignore'):
        phi_dot = np.where(missing, speed * np.sin(chi) / (radius * np.cos(beta)), phi_dot)
        beta_dot = np.where(missing, speed * np.cos(chi) / radius, beta_dot)
    d, eta2 = np.full(len(true), math.nan), np.full(len(true), math.nan)
    for k in range(len(true)):
        out = law.compute(float(phi[k]), float(beta[k]), float(phi_dot[k]), float(beta_dot[k]))
        if out.valid:
            d[k], eta2[k] = out.d, out.eta2
    stamps = np.asarray(ticks.time, dtype=float) + flight.t0
    order = np.argsort(true.time, kind='stable')
    t = np.asarray(true.time, dtype=float)[order]
    j = np.clip(np.searchsorted(t, stamps), 1, len(t) - 1)
    near = np.where(np.abs(t[j - 1] - stamps) <= np.abs(t[j] - stamps), j - 1, j)
    tolerance = 0.5 * float(np.median(np.diff(t)))
    pick = order[near]
    if not (np.all(np.abs(t[near] - stamps) <= tolerance + 1e-9)
            and np.all(np.isfinite(d[pick]) & np.isfinite(eta2[pick]))):
        return None    # a tick without its true state, or one the law cannot answer
    return d[pick], eta2[pick], np.asarray(phi)[pick], np.asarray(beta)[pick]


def report(path, out_dir='.', capture=CaptureParams(), params_file=None):
    """Print the report of ``path`` (bag or CSV), write the figure; return (summary, png)."""
    from kite_mpc.flightlog.identify import load_values
    flight = read_flight(path, topics=('kite_state', 'kite_state_true', 'guidance', 'roll_cmd',
                                       'mpc_decision'))
    require(flight, 'mpc_decision ticks (the mpc node\'s decisions)', 'ticks')
    if flight.truncated:
        print(f'{path}: the bag ends without its summary (the recorder was killed); '
              'reporting every complete chunk', file=sys.stderr)
    ticks = flight.ticks
    if flight.true_states is not None and len(flight.true_states):
        try:
            truth = true_track(flight, load_values(params_file, flight))
        except (ValueError, TypeError, OSError) as exc:   # ParameterError, FlightLogError
            print(f'{path}: kite_state_true cannot be judged ({exc}); judging the guidance d',
                  file=sys.stderr)
            truth = None
        if truth is None:
            print(f'{path}: kite_state_true does not give the true d at every tick (no true '
                  'state of its stamp, or no velocity); judging the guidance d',
                  file=sys.stderr)
        else:
            ticks.d_true, ticks.eta2_true, ticks.phi_true, ticks.beta_true = truth
    return run_report.render(ticks, out_dir, str(path), capture, flight.latency)


def parser(prog='report', description=None):
    """Return the argument parser shared by the flight-log tools' capture options."""
    p = argparse.ArgumentParser(prog=prog, description=description)
    p.add_argument('log', help='MCAP bag of the package\'s topics, or the per-tick CSV')
    p.add_argument('--out', default='.', help='folder for the figure (default: .)')
    p.add_argument('--d-cap', type=float, default=CaptureParams.d_cap,
                   help='[m] capture threshold on |d| (default %(default)s)')
    p.add_argument('--eta-cap', type=float, default=math.degrees(CaptureParams.eta_cap),
                   help='[deg] capture threshold on |eta2| (default %(default)s)')
    p.add_argument('--dwell', type=float, default=CaptureParams.dwell,
                   help='[s] time both thresholds must hold (default %(default)s)')
    return p


def main(argv=None):
    """Run ``report``; return the exit code (2: the log cannot be reported)."""
    p = parser(description='Flight report of a kite_mpc bag or per-tick CSV.')
    p.add_argument('--params-file', default=None, metavar='YAML',
                   help="the flight's parameters for its true d (default: the bag's recorded "
                        'ones over the shipped YAML)')
    args = p.parse_args(argv)
    capture = CaptureParams(d_cap=args.d_cap, eta_cap=math.radians(args.eta_cap),
                            dwell=args.dwell)
    try:
        report(args.log, args.out, capture, args.params_file)
    except (FlightLogError, OSError) as err:
        print(f'report: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    return 0


if __name__ == '__main__':
    sys.exit(main())
