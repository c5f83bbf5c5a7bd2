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
(:mod:`kite_mpc.evaluation.run_report`, the same code as for the CSV) and writes the
closed-loop figure ``DIR/<stem>.png``, its time axis from the first command. A file that
is neither, or a bag without ``mpc_decision`` ticks, exits with code 2 and says why.
"""

import argparse
import math
import sys

from kite_mpc.evaluation import run_report
from kite_mpc.evaluation.metrics import CaptureParams
from kite_mpc.flightlog.log import FlightLogError, read_flight, require

EXIT_BAD_INPUT = 2


def report(path, out_dir='.', capture=CaptureParams()):
    """Print the report of ``path`` (bag or CSV), write the figure; return (summary, png)."""
    flight = read_flight(path, topics=('kite_state', 'guidance', 'roll_cmd', 'mpc_decision'))
    require(flight, 'mpc_decision ticks (the mpc node\'s decisions)', 'ticks')
    if flight.truncated:
        print(f'{path}: the bag ends without its summary (the recorder was killed); '
              'reporting every complete chunk', file=sys.stderr)
    return run_report.render(flight.ticks, out_dir, str(path), capture, flight.latency)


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
    args = parser(description='Flight report of a kite_mpc bag or per-tick CSV.').parse_args(
        argv)
    capture = CaptureParams(d_cap=args.d_cap, eta_cap=math.radians(args.eta_cap),
                            dwell=args.dwell)
    try:
        report(args.log, args.out, capture)
    except (FlightLogError, OSError) as err:
        print(f'report: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    return 0


if __name__ == '__main__':
    sys.exit(main())
