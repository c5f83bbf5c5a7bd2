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
The README's headline claims (issue 15's targets), flown with the shipped files.

Against the best-tuned guidance law (its L0 swept, the MPC on top of that same law):
the paper-plant eight with config/kite_mpc.yaml, the realistic eight with
config/realistic_kite.yaml (EKF, the OCP's roll lag) over seeds 1-3. Shorter runs than
the README's record (docs/evaluation-results.md), the same thresholds as the issue.
"""

from dataclasses import replace
import math
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
import pytest

from kite_mpc.evaluation import scenarios as sc
from kite_mpc.evaluation import tuned as tu

#: the deterministic budget (one process: beside the real-time group, conftest.py)
pytestmark = [pytest.mark.integration, pytest.mark.untimed]
CONFIG = Path(get_package_share_directory('kite_mpc')) / 'config'


def _rows(setup, scenario, sweep, seeds):
    # the deterministic budget mode: the software's tracking, whatever the machine's load;
    # learning off: the MPC from the first tick (with learning, shipped, a run starts
    # handed over to K_GL while it learns: docs/learning.md, round 5)
    setup = replace(setup, budget_mode='deterministic',
                    mpc=replace(setup.mpc, learning=replace(setup.mpc.learning, enabled=False)))
    tuned = tu.tuned_comparison(setup, [scenario], ['guidance', 'mpc_strict'], sweep,
                                seeds=seeds, jobs=1)
    best = tuned['best'][scenario]
    rows = {(r['controller'], r['lookahead']): r for r in tuned['rows']}
    return best, rows[('guidance', best)], rows[('mpc_strict', best)]


def _check(gl, mpc, steady_d_ratio):
    summary = {k: (gl[k], mpc[k]) for k in ('steady_rms_d', 'steady_rms_d_std',
                                            'rms_roll_rate', 'capture_time', 'objective')}
    assert mpc['captured'] == mpc['n'], summary
    assert mpc['steady_d_vs_best_gl'] <= steady_d_ratio, summary
    # beyond the spread of the seeds
    assert mpc['steady_rms_d'] + mpc['steady_rms_d_std'] \
        < gl['steady_rms_d'] - gl['steady_rms_d_std'], summary
    assert mpc['roll_rate_vs_best_gl'] <= 1.2, summary
    assert mpc['capture_vs_best_gl'] <= 1.2, summary
    assert mpc['objective'] <= gl['objective'], summary
    assert mpc['mpc_share'] > 0.9 and math.isfinite(mpc['objective']), summary


def test_shipped_mpc_tracks_the_paper_eight_30_percent_tighter_than_the_best_guidance_law():
    best, gl, mpc = _rows(sc.load_setup(), 'eight_paper', [6.0, 8.0, 12.0], seeds=1)
    assert best < 20.0, best        # the tuned law, not the paper's L0
    _check(gl, mpc, 0.7)


def test_realistic_kite_profile_tracks_the_realistic_eight_20_percent_tighter():
    setup = sc.load_setup(str(CONFIG / 'realistic_kite.yaml'))
    assert setup.estimator.enabled and setup.mpc.roll_lag > 0.0
    best, gl, mpc = _rows(setup, 'eight_realistic', [10.0, 15.0], seeds=3)
    assert best == setup.lookahead == 12.0, best    # the profile ships the best L0
    _check(gl, mpc, 0.8)


@pytest.mark.parametrize('name', sorted(p.name for p in CONFIG.glob('*.yaml')
                                        if p.name != 'kite_mpc.yaml'))
def test_every_partial_config_names_known_parameters_in_range(name):
    from kite_mpc.nodes import parameters as params
    overlay = params.load_yaml_values(str(CONFIG / name))
    assert overlay and set(overlay) <= set(params.SPEC_BY_NAME), set(overlay)
    values = params.load_yaml_values(params.default_params_file())
    values.update(overlay)
    params.check_values(values)           # raises ParameterError naming the parameter
    params.mpc_params(values), params.estimator_params(values), params.plant_params(values)
