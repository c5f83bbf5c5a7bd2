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
The link's delays alone, ROS-free: a fixed state delay and command delay, one MPC loop.

    . scripts/env.sh
    nice python benchmarks/link_delay.py [--state-delay 0.05] [--command-delay 0.05]
        [--age 0.05] [--dead-time 0.05] [--path at_q|at_x0] [--duration 30]

``kite_mpc.evaluation.scenarios.simulate`` on eight_paper (the paper plant, the MPC's own
kinematics) with the MPC adapter (the curvature at Q held, as the node without
mpc.curvature_ahead); the plant's measurement reaches the loop --state-delay s late (a
whole number of sample periods), the command acts --command-delay s after its tick;
the MPC gets ``state_age`` = --age (what mpc.compensate_age + mpc.link_delay give it) and
mpc.dead_time = --dead-time. --path at_x0 takes the curvature where x0 is (age + dead
time past Q, the node's fix of issue 33), at_q at the state's Q. Prints the RMS d after
10 s and the MPC's share. Not a test.
"""

import argparse
import collections
from dataclasses import replace
import math

import numpy as np

from kite_mpc.evaluation import scenarios as sc
from kite_mpc.evaluation.controllers import MpcAdapter


def delayed(make_plant, ticks):
    """Return make_plant with measure() ``ticks`` calls late (one call per tick)."""
    def make(pp, kite):
        plant = make_plant(pp, kite)
        buf = collections.deque(maxlen=ticks + 1)
        measure, reset = plant.measure, plant.reset

        def late():
            buf.append(measure())
            return buf[0]

        def fresh(**kw):
            buf.clear()
            return reset(**kw)
        plant.measure, plant.reset = late, fresh
        return plant
    return make


def main():
    """Fly one loop; print its steady RMS d."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--state-delay', type=float, default=0.05)
    ap.add_argument('--command-delay', type=float, default=0.05)
    ap.add_argument('--age', type=float, default=0.05)
    ap.add_argument('--dead-time', type=float, default=0.05)
    ap.add_argument('--path', choices=('at_q', 'at_x0'), default='at_x0')
    ap.add_argument('--duration', type=float, default=30.0)
    args = ap.parse_args()
    from kite_mpc.nodes.plan import PlanPublisher
    setup = sc.load_setup(command_delay=args.command_delay)
    sc.make_plant = delayed(sc.make_plant, int(round(args.state_delay / setup.sample_period)))
    mpc = replace(setup.mpc, dead_time=args.dead_time)
    ctl = MpcAdapter('mpc', mpc, setup.kite, setup.lookahead, setup.sample_period, None)
    step, age = ctl._mpc.step, args.age

    def aged_step(*a, **kw):
        return step(*a, **dict(kw, state_age=age))
    ctl._mpc.step = aged_step
    plan = PlanPublisher.__new__(PlanPublisher)     # its curvature(), no node
    plan._values = {'mpc.curvature_ahead': False}
    lead = age if args.path == 'at_x0' else None
    ctl._curvature = lambda obs: plan.curvature(ctl._mpc, obs.path, obs, None, lead)
    scenario = sc.scenarios_by_name(['eight_paper'], duration=args.duration)[0]
    tr = sc.simulate(setup, scenario, ctl, seed=0)
    ctl.close()
    steady = tr.time >= 10.0
    print(f'state delay {args.state_delay:g} s, command delay {args.command_delay:g} s, '
          f'age {age:g} s, dead time {args.dead_time:g} s, path {args.path}: RMS d '
          f'{math.sqrt(np.nanmean(tr.d[steady] ** 2)):.3f} m, mpc share '
          f'{np.mean(tr.law[steady] == "mpc"):.2f}')


if __name__ == '__main__':
    main()
