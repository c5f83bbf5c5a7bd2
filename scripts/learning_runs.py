#!/usr/bin/env python3
# Copyright 2026 kite_mpc developers
# SPDX-License-Identifier: Apache-2.0
"""
The learning runs of docs/learning.md: one JSON line per seed (steady from the third lap).

    python scripts/learning_runs.py TAG MODE LEARN DURATION L0 SEEDS [SCENARIO]
    python scripts/learning_runs.py autoL auto 1 160 12 1,2,3,4,5
    PRELEARN=160 python scripts/learning_runs.py autoPre auto 1 160 12 1,2,3,4,5

MODE guidance | mpc | auto (guidance flies K_GL, the others mpc_strict, the shipped cost);
LEARN 1/0 sets learning.enabled; deterministic budget mode. Environment: CFG a parameter
file over the shipped YAML, LEARN_SET="size=20 basis=fourier" learning.* overrides,
PRELEARN=T a first flight of T s on seed 100 whose profile every seed's run starts from.
"""

from dataclasses import replace
import json
import os
import sys

import numpy as np

from kite_mpc.evaluation import controllers as ctl
from kite_mpc.evaluation import scenarios as sc
from kite_mpc.evaluation.metrics import lap_rms
from kite_mpc.evaluation.tuned import with_lookahead


def _typed(template, text):
    kind = type(template)
    return (text == '1') if kind is bool else kind(text)


def main(argv):
    """Run the seeds and print one JSON line each."""
    tag, mode, learn, duration, lookahead, seeds = argv[:6]
    scenario_name = argv[6] if len(argv) > 6 else 'eight_dynamic'
    setup = replace(with_lookahead(sc.load_setup(os.environ.get('CFG')), float(lookahead)),
                    budget_mode='deterministic')
    lp = setup.mpc.learning
    extra = dict(a.split('=') for a in os.environ.get('LEARN_SET', '').split() if a)
    changes = {k: _typed(getattr(lp, k), v) for k, v in extra.items()}
    lp = replace(lp, enabled=learn == '1', **changes)
    mpc = replace(setup.mpc, learning=lp,
                  mode=mode if mode != 'guidance' else setup.mpc.mode)
    scenario = replace(sc.scenarios_by_name([scenario_name])[0], duration=float(duration))
    name = 'guidance' if mode == 'guidance' else 'mpc_strict'
    c = ctl.make_controller(name, setup.kite, setup.lookahead, setup.sample_period, None, mpc)
    path = sc.cached_path(*sc.scenario_path_params(setup, scenario))
    if os.environ.get('PRELEARN'):     # a first flight; each run then loads its profile
        profile = os.path.abspath(f'prelearned_{tag}.json')
        sc.simulate(setup, replace(scenario, duration=float(os.environ['PRELEARN'])), c,
                    seed=100)
        c.learner.save(profile)
        c.close()
        mpc = replace(mpc, learning=replace(lp, file=profile))     # as learning.file
        c = ctl.make_controller(name, setup.kite, setup.lookahead, setup.sample_period,
                                None, mpc)
    for seed in (int(x) for x in seeds.split(',')):
        tr = sc.simulate(setup, scenario, c, seed=seed)
        lap, laps = lap_rms(tr.time, tr.d_true, tr.speed, path.length)
        steady = tr.time >= 2.0 * lap
        rate = np.diff(tr.roll_cmd) / np.diff(tr.time)
        row = dict(tag=tag, seed=seed,
                   steady_rms_d=float(np.sqrt(np.nanmean(tr.d_true[steady] ** 2))),
                   steady_rate=float(np.sqrt(np.nanmean(rate[steady[1:]] ** 2))),
                   mpc_share=float(np.mean(tr.law[steady] == 'mpc')), lap=float(lap),
                   laps=[float(x) for x in laps])
        change = np.flatnonzero(tr.law[1:] != tr.law[:-1]) + 1
        row['switches'] = [[round(float(tr.time[i]), 1), str(tr.law[i])] for i in change]
        learner = getattr(c, 'learner', None)
        if learner is not None:
            row['learner'] = learner.summary()
        print(json.dumps(row), flush=True)
    c.close()


if __name__ == '__main__':
    main(sys.argv[1:])
