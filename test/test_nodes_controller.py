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

"""The installed ``controller`` (plant + guidance + mpc in one process) over real DDS."""

import csv
import signal

import loop_checks as checks
import pytest
from ros_processes import Probe, Topology

pytestmark = pytest.mark.integration
NAMESPACE = '/it_controller'


@pytest.fixture(scope='module')
def loop(ros, tmp_path_factory):
    folder = tmp_path_factory.mktemp('controller')
    record = folder / 'ticks.csv'
    probe = Probe(NAMESPACE, floor_period=checks.DELTA)
    topology = Topology('controller', NAMESPACE,
                        dict(checks.OFFSET_PARAMS, record_file=str(record), status_period=1.0),
                        log_dir=folder)
    topology.record = record
    topology.probe = probe
    try:
        yield topology
    finally:
        topology.stop(signal.SIGKILL)
        probe.close()


def test_roll_cmd_arrives_once_per_sample_period(loop):
    checks.check_roll_cmd_rate(loop.probe)


def test_closed_loop_captures_the_path_from_an_initial_offset(loop):
    checks.check_captures_from_offset(loop.probe, loop.record)


def test_out_of_range_and_read_only_changes_are_refused_while_the_loop_runs(loop):
    checks.check_refusals_keep_the_loop_running(loop.probe)


def test_solver_rebuild_at_run_time_keeps_the_ticks_on_time(loop):
    checks.check_solver_rebuild_at_run_time(loop.probe)


def test_starved_budget_sends_the_guidance_command_every_tick_and_counts_misses(loop):
    checks.check_starved_budget(loop.probe)


def test_status_line_reports_tick_rate_mpc_share_and_cross_track_rms(loop):
    text = loop.process('controller').output()
    lines = [line for line in text.splitlines() if 'tick rate' in line]
    assert lines, text[-2000:]
    assert 'MPC commands' in lines[-1] and 'cross-track RMS' in lines[-1]


def test_sigint_ends_the_controller_with_exit_code_0_and_a_complete_record(loop):
    code = loop.process('controller').stop(signal.SIGINT, timeout=15.0)
    assert code == 0, loop.outputs()
    with open(loop.record, newline='') as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) > 100
    from kite_mpc.evaluation.metrics import CSV_COLUMNS
    assert set(CSV_COLUMNS) <= set(rows[0])
    laws = {r['law'] for r in rows}
    assert 'mpc' in laws and laws <= {'mpc', 'guidance', 'hold', 'loiter'}
    assert all(r['phi'] != 'nan' for r in rows[-20:]), 'record lacks the kite position'
