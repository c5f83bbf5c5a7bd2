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
Short version of benchmarks/long_run.py: 2 min of flight on the core, 20 s through ROS.

Both on the realistic plant. Core: every tick a finite command within +-psi_max (no
missed tick), no non-finite cross-track distance, the kite stays captured, resident
memory grows by less than CORE_RSS_GROWTH. ROS (``controller`` with record_file): exit
code 0, commands missing from the timer's grid within loop_checks' COUNT_TOLERANCE (the
VM stalls now and then; the benchmark reports the exact count), every |roll_cmd| <=
psi_max, nothing non-finite, memory growth below ROS_RSS_GROWTH after start-up.
"""

import long_run
import loop_checks as checks
import pytest

from kite_mpc.nodes import parameters as params

CORE_DURATION, CORE_WINDOW = 120.0, 60.0   # [s] flight time
ROS_DURATION, ROS_WINDOW = 20.0, 10.0      # [s] real time
CORE_RSS_GROWTH = 15.0                     # [MB] over the core run (first tick -> end)
ROS_RSS_GROWTH = 15.0                      # [MB] over the ROS run (first tick -> end)
CAPTURED_RMS = 5.0                         # [m] cross-track RMS of the 2nd core window
SHIPPED = params.load_yaml_values(params.default_params_file())
PSI_MAX = SHIPPED['kite.psi_max']
DELTA = SHIPPED['mpc.sample_period']       # [s] one tick per period (run_core's setup)


def test_core_closed_loop_for_two_minutes_misses_no_tick_and_does_not_grow():
    rows, summary = long_run.run_core(CORE_DURATION, CORE_WINDOW, progress=False)
    assert summary['ticks'] == round(CORE_DURATION / DELTA)
    assert summary['missed'] == 0 and summary['non_finite'] == 0, summary
    assert not summary['at_edge'], 'the kite hit the ground or the zenith clamp'
    assert rows[-1]['d_rms'] < CAPTURED_RMS, rows
    growth = summary['rss_end_mb'] - summary['rss_start_mb']
    assert growth < CORE_RSS_GROWTH, summary


#: [s] start-up of the controller process before its first tick
STARTUP_ALLOWANCE = 2.0


@pytest.mark.integration
def test_controller_for_twenty_seconds_keeps_every_tick_bounded_and_does_not_grow(
        ros, tmp_path):
    rows, summary = long_run.run_ros(ROS_DURATION, ROS_WINDOW, tmp_path,
                                     namespace='/it_long_run', progress=False)
    assert summary['exit_code'] == 0
    assert summary['missed'] <= checks.COUNT_TOLERANCE * summary['expected'], summary
    # run_duration counts from the process start: node creation, loading the compiled
    # solver and the first guidance message come before the first tick (missed slots after
    # it are checked above)
    assert summary['ticks'] >= (1.0 - checks.COUNT_TOLERANCE) * (
        ROS_DURATION - STARTUP_ALLOWANCE) / checks.DELTA, summary
    assert summary['non_finite'] == 0 and summary['max_abs_roll'] <= PSI_MAX, summary
    assert summary['max_interval'] < checks.INTERVAL_MAX, summary
    assert summary['rss_end_mb'] - summary['rss_start_mb'] < ROS_RSS_GROWTH, summary
