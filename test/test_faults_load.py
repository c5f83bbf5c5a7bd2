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
Fault table, load row: with a core saturated by a busy process the MPC keeps its period.

The ``controller`` closed loop runs while benchmarks/load_jitter.py's busy loop spins on
the last core. The load is what the busy process gets: its CPU share is measured and
reported (a busy machine gives it less), never a precondition. Judged is the node only:
its commands against the bare-timer floor under the same load in the same window
(loop_checks.check_window), |roll_cmd| <= psi_max, the process alive and the MPC still
getting through (benchmarks/load_jitter.py measures the jitter and the MPC share, idle
vs loaded).
"""

import time

import load_jitter
import loop_checks as checks
import pytest
from ros_processes import diag_values, Probe, Topology

from kite_mpc.nodes import parameters as params

pytestmark = pytest.mark.integration
NAMESPACE = '/it_faults_load'
WINDOW = 6.0   # [s]
PSI_MAX = params.load_yaml_values(params.default_params_file())['kite.psi_max']


def test_mpc_keeps_its_period_with_a_core_saturated_by_a_busy_process(
        ros, tmp_path, record_property):
    probe = Probe(NAMESPACE, floor_period=checks.DELTA)
    topology = Topology('controller', NAMESPACE, {'diagnostics.period': 0.5},
                        log_dir=tmp_path)
    try:
        checks.wait_for_commands(probe)
        with load_jitter.busy_load(1) as procs:
            t0 = time.monotonic()
            busy = load_jitter.cpu_share([p.pid for p in procs], WINDOW)
            t1 = time.monotonic()
            status = probe.wait_for(lambda: probe.last_status('mpc', t1), 5.0)
        rolls = [(t, v) for t, v in probe.rolls_since(t0) if t < t1]
        alive = topology.process('controller').alive()
    finally:
        topology.stop()
        probe.close()
    record_property('busy_loop_cpu_share', round(busy, 3))
    print(f'load applied: the busy loop got {busy:.0%} of a core over {t1 - t0:.1f} s')
    assert busy > 0.0, 'the busy loop did not run at all'
    checks.check_window(probe, t0, t1)
    assert max(abs(v) for _, v in rolls) <= PSI_MAX
    assert alive, topology.outputs()
    values = diag_values(status)
    assert int(values['mpc_commands']) > 0   # the MPC still gets through (share: benchmark)
