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
Every file the package writes loads where it is meant to (issue 37 item 1).

``identify``'s profile (every value kept, every value fitted, a mix) through the nodes'
layered loader (``parameter_files.load_layered``, rclpy's own YAML reader below it) and
``evaluate --config`` (``scenarios.load_setup``); ``learn``'s JSON (the learner's
``save``) through what ``learning.file`` loads (``ResidualLearner.load``, as the mpc
node's ``NodeLearning.attach`` calls it); the campaign's files (``campaign.json`` and the
per-case parameter file of a worker) through their readers.
"""

import math

import numpy as np
import pytest

from kite_mpc.evaluation import scenarios as sc
from kite_mpc.flightlog import identify as idf
from kite_mpc.flightlog import profile
from kite_mpc.nodes import parameter_files as pf
from kite_mpc.nodes import parameters as params


@pytest.fixture(scope='module')
def values():
    return params.load_layered(sc.default_config_file())


def _found(values, lift_kept, lookahead_kept, rate_known, latency=math.nan):
    """Return an Identified whose law check keeps or changes C_L and L0 as asked."""
    found = idf.Identified(
        dead_time=0.045, dead_time_interval=(0.03, 0.06), roll_lag=0.22,
        roll_lag_interval=(0.18, 0.27),
        rate_limit=0.71 if rate_known else math.inf,
        rate_limit_interval=(0.6, 0.8) if rate_known else (0.4, math.inf),
        saturation=0.03 if rate_known else 0.0, rate_on_command=False, turn_gain=0.31,
        turn_gain_se=0.01, gravity=8.5, gravity_se=0.3, bias=0.001, r2=0.97,
        position_noise=0.31, velocity_noise=0.29, noise_samples=6000, duration=90.0,
        commands=1800, excitation=0.3, latency=latency)
    flown_lift = float(values['kite.lift_coefficient'])
    flown_l0 = float(values['guidance.lookahead'])
    fitted = profile.fitted_kite(params.kite_params(values), found.turn_gain).lift_coefficient
    found.law = profile.LawCheck(
        flown_lift=flown_lift, flown_lookahead=flown_l0, flown=1.2, fitted_lift=fitted,
        sweep_flown_lift=[(12.0, 1.1), (flown_l0, 1.2)],
        sweep_fitted_lift=[(12.0, 1.0), (flown_l0, 1.15)],
        lift=math.nan if lift_kept else fitted,
        lookahead=math.nan if lookahead_kept else 12.0, best=1.0)
    return found


CASES = {
    # a K_GL-only log of a light kite: the law keeps C_L and L0, no rate limit
    'every value kept': dict(lift_kept=True, lookahead_kept=True, rate_known=False),
    'every value fitted': dict(lift_kept=False, lookahead_kept=False, rate_known=True,
                               latency=0.012),
    'a mix': dict(lift_kept=True, lookahead_kept=False, rate_known=True),
}


@pytest.mark.parametrize('case', sorted(CASES))
def test_identifys_profile_loads_in_the_nodes_and_in_evaluate(values, tmp_path, case):
    found = _found(values, **CASES[case])
    out = tmp_path / 'my_kite.yaml'
    out.write_text(profile.parameter_file(found, values, 'flight.mcap'))
    written = params.load_yaml_values(str(out))
    # the nodes' loader: over the shipped YAML, every node that gets a section
    merged = pf.load_layered(sc.default_config_file(), str(out))
    everyone = pf.read_parameter_files([sc.default_config_file(), str(out)],
                                       nodes=tuple(pf.NODES))
    for name, value in written.items():
        assert merged[name] == pytest.approx(value), name
        assert everyone[name] == pytest.approx(value), name
    latency = found.latency if math.isfinite(found.latency) else 0.0
    # the MPC predicts x0 over the loop's whole delay (docs/design.md, "Who predicts")
    assert merged['mpc.dead_time'] == pytest.approx(found.dead_time + latency, abs=1e-4)
    assert merged['estimator.dead_time'] == pytest.approx(found.dead_time, abs=1e-4)
    assert merged['mpc.roll_lag'] == pytest.approx(found.roll_lag)
    kept = CASES[case]
    assert ('kite.lift_coefficient' in written) == (not kept['lift_kept'])
    assert ('guidance.lookahead' in written) == (not kept['lookahead_kept'])
    assert ('kite.roll_rate_max' in written) == kept['rate_known']
    # evaluate --config
    setup = sc.load_setup(str(out))
    assert setup.lookahead == merged['guidance.lookahead']
    assert setup.kite.lift_coefficient == pytest.approx(merged['kite.lift_coefficient'])
    if kept['rate_known']:
        assert setup.kite.roll_rate_max == pytest.approx(found.rate_limit, abs=1e-3)


def test_a_section_with_nothing_written_is_no_null_key(values):
    text = profile.parameter_file(_found(values, **CASES['every value kept']), values, 'x')
    assert '\n    kite:\n' not in text
    assert '    # kite: (nothing written)' in text
    assert '# lift_coefficient: kept' in text and '# roll_rate_max: not identifiable' in text


def test_learns_json_loads_into_the_learner_learning_file_builds(values, tmp_path):
    from dataclasses import replace
    from kite_mpc.residual import make_learner
    from test_learning import fly_synthetic
    mpc = params.mpc_params(values)
    on = replace(mpc, learning=replace(mpc.learning, enabled=True))
    delta, l0 = float(values['mpc.sample_period']), float(values['guidance.lookahead'])
    learner = make_learner(on, delta, l0)        # as learn builds it (learning on)
    fly_synthetic(learner, 120.0)
    assert learner.active
    out = tmp_path / 'learned.json'
    learner.save(str(out))
    node_side = make_learner(on, delta, l0)       # as the mpc node builds it
    node_side.load(str(out))
    grid = np.linspace(0.0, learner.path_length, 50, endpoint=False)
    assert np.allclose(node_side.residual_at(grid, 40.0), learner.residual_at(grid, 40.0))
    # 'applies' of the summary is judged by the last sample's abar, which a file does not
    # carry: the loaded profile applies at the same abar as the learner that wrote it
    loaded, written = node_side.summary(), learner.summary()
    assert loaded.pop('applies') is False and written.pop('applies') is True
    assert loaded == pytest.approx(written, nan_ok=True)
    assert node_side.applies(learner.lift_bound) and learner.applies(learner.lift_bound)
    # evaluate: a run with learning.file starts from it, as the node's
    from kite_mpc.evaluation.controllers import MpcAdapter
    with_file = replace(on, learning=replace(on.learning, file=str(out)))
    adapter = MpcAdapter('auto', with_file, params.kite_params(values), l0, delta, None)
    try:
        adapter.reset()
        assert np.allclose(adapter.learner.residual_at(grid, 40.0),
                           learner.residual_at(grid, 40.0))
        assert adapter.learner.covered
    finally:
        adapter.close()


def test_the_campaigns_files_load_in_their_readers(tmp_path):
    from kite_mpc.evaluation import campaign as cp
    from kite_mpc.evaluation import report
    from kite_mpc.evaluation import runner
    from kite_mpc.evaluation.campaign import plan as plan_module
    from kite_mpc.evaluation.campaign.sampling import base_values, case_values
    doc = dict(name='roundtrip', scenarios=['eight_paper'], controllers=['guidance'],
               l0_sweep=[10.0, 20.0], seeds=2, cases=3, seed=5, duration=6.0,
               parameters={'kite.mass': [15.0, 30.0], 'mpc.max_iterations': [20, 60],
                           'plant.wind_speed': [6.0, 14.0, 'log']},
               set={'estimator.enabled': False, 'learning.file': ''})
    plan = cp.Plan.make(cp.make_campaign(doc))
    plan_module.write_plan_file(tmp_path, plan)
    plan_module.check_plan_file(tmp_path, plan)        # the same campaign: accepted
    loaded = report.load(tmp_path)
    assert loaded is not None
    # each case's values as a worker writes them (a parameter file) and evaluate reads it
    base = base_values(plan.campaign)
    for _, overlay in cp.sample_cases(plan.campaign):
        setup = runner.setup_from_values(case_values(base, overlay))
        assert setup.kite.mass == pytest.approx(overlay['kite.mass'])
        assert setup.mpc.max_iterations == overlay['mpc.max_iterations']
        assert setup.realistic.wind_speed == pytest.approx(overlay['plant.wind_speed'])
        assert setup.estimator.enabled is False
