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
``identify``: the kite's roll actuator, turn rate and sensor noise from a flight log.

    ros2 run kite_mpc identify FLIGHT.mcap --out MY_KITE.yaml [--params-file KITE.yaml]

From ``kite_state`` (phi, beta and their rates) and ``roll_cmd`` (with its receive time)
alone; the tether length and the kite's mass, area and air density come from
``--params-file`` over the shipped YAML (or the bag's recorded parameters). The model and
the joint fit of dead time, lag and rate limit: :mod:`kite_mpc.flightlog.fit`; the noise:
:func:`~kite_mpc.flightlog.fit.white_noise`; the law's check on the fitted model and the
file written: :mod:`kite_mpc.flightlog.profile`.

Refused (exit code 2, naming what is missing): no kite_state or no velocities in it, no
roll_cmd, less than ``MIN_DURATION`` s of both, a command that does not excite the roll
(range below ``MIN_EXCITATION``), or a roll response the fit cannot pin down (the 95 %
interval of dead time + lag wider than ``MAX_DELAY_INTERVAL`` of it and than
``MIN_DELAY_INTERVAL``). A rate limit the
log cannot pin down is no refusal: the file says so. Nor are a dead time and a lag that
the log cannot tell apart (a K_GL flight: each interval wide, typically a ridge where one
longer and the other shorter predict it as well): the file keeps the pair that predicts
the flight best, with their profile intervals, says that they are not identifiable alone
and which flight separates them (:func:`~kite_mpc.flightlog.profile.separation_note`).
"""

import argparse
from dataclasses import dataclass
import math
import sys
from typing import Optional, Tuple

import numpy as np

from kite_mpc.flightlog import fit as ft
from kite_mpc.flightlog.fit import FlightLogError
from kite_mpc.flightlog.log import read_flight
from kite_mpc.flightlog.profile import (law_check, LawCheck, LOOKAHEADS, parameter_file,
                                        separation_note)

EXIT_BAD_INPUT = 2
#: [-] widest 95 % interval of dead time + lag, relative to their sum (or at least
#: MIN_DELAY_INTERVAL [s]), that is accepted: 90 s K_GL-only flights of the benchmark's
#: kites gave up to 0.37 s, the weak test log (1.5 deg steps, 1.5 m noise) 0.53 s
MAX_DELAY_INTERVAL = 1.0
MIN_DELAY_INTERVAL = 0.45


@dataclass
class Identified:
    """What the fit found; each value with its quality."""

    dead_time: float                  # [s] T_d
    dead_time_interval: Tuple[float, float]
    roll_lag: float                   # [s] T_r
    roll_lag_interval: Tuple[float, float]
    rate_limit: float                 # [rad/s] of the actual roll (inf: none / not identifiable)
    rate_limit_interval: Tuple[float, float]   # (low, inf): not identifiable
    saturation: float                 # [-] share of the flight the rate limit binds
    rate_on_command: bool             # [-] the limit acts on the command, not the roll
    turn_gain: float                  # [1/m] K = F_lift / (m v^2)
    turn_gain_se: float               # [1/m] standard error
    gravity: float                    # [m/s^2] G
    gravity_se: float                 # [m/s^2]
    bias: float                       # [rad/s] b
    r2: float                         # [-] of the turn-rate fit
    position_noise: float             # [m] white, per axis
    velocity_noise: float             # [m/s] white, per axis
    noise_samples: int                # [-] residuals behind each noise value
    duration: float                   # [s] flight used
    commands: int                     # [-] roll commands used
    excitation: float                 # [rad] 5-95 % range of the roll command
    latency: float = math.nan         # [s] median state-to-command latency (ticks), if any
    law: Optional[LawCheck] = None    # K_GL on the fitted model: flown against fitted
    separable: bool = True            # [-] the log pins the dead time and the lag down each
    correlation: float = math.nan     # [-] of dead time and lag over the 95 % region
    delay_interval: Tuple[float, float] = (math.nan, math.nan)   # [s] dead time + lag
    turn_gain_interval: Tuple[float, float] = (math.nan, math.nan)   # [1/m] 95 %, profile

    @property
    def lookahead(self):
        """Return the L0 the law gets [m] (nan: no sweep, or the flown one stays)."""
        return self.law.lookahead if self.law is not None else math.nan


def identify(flight, values, rate_limit=None, lookaheads=LOOKAHEADS, sweep=True, strict=True):
    """
    Return the Identified of a Flight (``values``: the kite's parameter values).

    ``rate_limit`` [rad/s] of the actual roll: None fits it, inf: none.
    ``strict``: refuse a dead time or lag whose interval is too wide (False: report it).
    ``sweep``: fly the law's check (:func:`~kite_mpc.flightlog.profile.law_check`).
    """
    data = ft.flight_data(flight, values['kite.tether_length'])
    excitation = ft.check_excitation(data, flight.source)
    a = ft.fit_actuator_and_turn_rate(data, rate_limit)
    total = a.dead_time + a.roll_lag
    lo, hi = a.delay_interval
    widest = max(MAX_DELAY_INTERVAL * total, MIN_DELAY_INTERVAL)
    if strict and not (hi - lo <= widest):
        raise FlightLogError(
            f'{flight.source}: cannot identify the roll response: dead time + lag has the '
            f'95 % interval {lo:.3f}-{hi:.3f} s, wider than {widest:.3f} s (dead time '
            f'{a.dead_time_interval[0] * 1e3:.0f}-'
            f'{a.dead_time_interval[1] * 1e3:.0f} ms, lag {a.roll_lag_interval[0]:.3f}-'
            f'{a.roll_lag_interval[1]:.3f} s; not enough excitation in roll_cmd: fly the '
            'excitation manoeuvre, ros2 run kite_mpc excite)')
    pos, vel, n_noise = ft.white_noise(data)
    latency = math.nan
    if flight.latency is not None and np.any(np.isfinite(flight.latency)):
        latency = float(np.nanmedian(flight.latency))
    found = Identified(
        dead_time=a.dead_time, dead_time_interval=a.dead_time_interval,
        roll_lag=a.roll_lag, roll_lag_interval=a.roll_lag_interval, rate_limit=a.rate_limit,
        rate_limit_interval=a.rate_limit_interval, saturation=a.saturation,
        rate_on_command=a.rate_on_command,
        turn_gain=float(a.coef[0]), turn_gain_se=float(a.se[0]), gravity=float(a.coef[1]),
        gravity_se=float(a.se[1]), bias=float(a.coef[2]), r2=float(a.r2),
        position_noise=pos, velocity_noise=vel, noise_samples=n_noise,
        duration=float(data.t[-1]), commands=int(len(data.cmd_t)), excitation=excitation,
        latency=latency, separable=a.separable, correlation=a.correlation,
        delay_interval=a.delay_interval, turn_gain_interval=a.gain_interval)
    if sweep and lookaheads:
        found.law = law_check(values, found, lookaheads, speed=float(np.median(data.v)))
    return found


def load_values(params_file, flight):
    """Return the parameter values: the shipped YAML, the bag's recorded ones, the file."""
    from kite_mpc.evaluation.scenarios import default_config_file
    from kite_mpc.nodes import parameters as params
    values = params.load_layered(default_config_file())
    values.update({k: v for k, v in flight.parameters.items() if k in values})
    if params_file:
        try:
            values.update(params.load_yaml_values(params_file))
        except (OSError, ValueError) as exc:
            raise FlightLogError(f'cannot read --params-file {params_file}: {exc}') from exc
    return values


def main(argv=None):
    """Run ``identify``; return the exit code (2: the log cannot identify the kite)."""
    p = argparse.ArgumentParser(prog='identify', description='Fit the kite (dead time, roll '
                                'lag, rate limit, turn-rate gain, gravity term, noise, best '
                                'L0) to a log.')
    p.add_argument('log', help="MCAP bag with kite_state and roll_cmd")
    p.add_argument('--out', required=True, help='partial parameter file to write (YAML)')
    p.add_argument('--params-file', default='', help='the kite: tether, mass, area, density, '
                   'path (over the shipped YAML and the bag\'s recorded parameters)')
    p.add_argument('--l0-sweep', type=float, nargs='*', default=list(LOOKAHEADS),
                   help='[m] look-ahead distances flown on the fitted model (none: no sweep)')
    p.add_argument('--rate-limit', type=float, default=None,
                   help='[rad/s] rate limit of the actual roll, if known (0: none; default: '
                        'fitted jointly with the dead time and the lag)')
    args = p.parse_args(argv)
    try:
        flight = read_flight(args.log, topics=('kite_state', 'roll_cmd', 'mpc_decision'))
        values = load_values(args.params_file, flight)
        limit = None if args.rate_limit is None else (args.rate_limit or math.inf)
        found = identify(flight, values, limit, tuple(args.l0_sweep), bool(args.l0_sweep))
        text = parameter_file(found, values, args.log)
        with open(args.out, 'w') as handle:
            handle.write(text)
    except (FlightLogError, OSError) as err:
        print(f'identify: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    print(text, end='')
    if not found.separable:
        print(f'identify: {separation_note(found)}', file=sys.stderr)
    if not math.isfinite(found.rate_limit):
        print('identify: the rate limit is not identifiable from this flight; fly `excite` '
              'with excitation.kind: rate to find it', file=sys.stderr)
    print(f'identify: wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
