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
Summarise a per-tick flight record and plot it (the CSV of the ROS ``controller``, or a bag).

    ros2 run kite_mpc report closed_loop.csv --out DIR     (kite_mpc.flightlog.report)

prints duration, ticks, the share of MPC commands, fallbacks by reason, which d it judged
(the true one where the record has it: a bag of the simulated plant), the capture time,
the cross-track RMS after capture and in the steady state (capture + ``SETTLE``), the
RMS roll-command rate (whole run and steady state), the solve-time median / p99 and the
state-to-command latency, and writes ``DIR/<stem>.png`` (d(t), eta2(t), roll(t) and the
path view). Tick times count from the first command (the stamp of the state it
answered). The same from a bag: the one ``report`` command reads both.
"""

import math
from pathlib import Path

import numpy as np

from kite_mpc.evaluation.figures import run_report_figure
from kite_mpc.evaluation.metrics import (CaptureParams, fallback_counts, mpc_share, SETTLE,
                                         tracking)

#: which d a summary judged (``judged_d``): the simulator's truth, or what the loop saw
JUDGED = {'true': 'true cross-track d (kite_state_true, the simulated plant)',
          'guidance': "the guidance message's d (the measured or estimated state)"}


def _percentile(values, q):
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(np.percentile(values, q)) if values.size else math.nan


def summarize(trajectory, capture=CaptureParams(), latency=None, settle=SETTLE):
    """
    Return the run summary of a recorded trajectory as an ordered dict.

    Capture, RMS d, the steady window and the roll-command rate are ``evaluate``'s own
    (:func:`kite_mpc.evaluation.metrics.tracking`), on the true d where the trajectory has
    it (``judged_d`` says which: a key of :data:`JUDGED`).
    """
    tr = trajectory
    figures = tracking(tr.time, tr.track_d, tr.track_eta2, tr.roll_cmd, capture, settle)
    latency = np.full(len(tr), math.nan) if latency is None else np.asarray(latency, float)
    return {
        'duration_s': float(tr.time[-1] - tr.time[0]) if len(tr) > 1 else 0.0,
        'ticks': len(tr),
        'mpc_share': mpc_share(tr.law),
        'fallbacks': fallback_counts(tr.law, tr.reason),
        'judged_d': 'guidance' if tr.d_true is None else 'true',
        'capture_time_s': figures.capture_time,
        'rms_d_after_capture_m': figures.rms_d,
        'max_d_after_capture_m': figures.max_d,
        'steady_rms_d_m': figures.steady_rms_d,
        'roll_rate_rms_rad_s': figures.rms_roll_rate,
        'steady_roll_rate_rms_rad_s': figures.steady_rms_roll_rate,
        'solve_time_median_s': _percentile(tr.solve_time, 50),
        'solve_time_p99_s': _percentile(tr.solve_time, 99),
        'latency_median_s': _percentile(latency, 50),
        'latency_p99_s': _percentile(latency, 99),
        'settle_s': float(settle),
    }


def _ms(value):
    return f'{1e3 * value:.2f} ms' if math.isfinite(value) else 'n/a'


def format_summary(summary, name=''):
    """Return the summary as the short text block the CLI prints."""
    fb = summary['fallbacks']
    fallbacks = ', '.join(f'{k}: {v}' for k, v in sorted(fb.items())) if fb else 'none'
    t_c = summary['capture_time_s']
    lines = [
        f'run {name}'.rstrip(),
        f"  duration            {summary['duration_s']:.2f} s, {summary['ticks']} ticks",
        f"  MPC command out     {100.0 * summary['mpc_share']:.1f} % of ticks",
        f'  fallbacks           {fallbacks}',
        f"  d judged            {JUDGED.get(summary.get('judged_d'), 'n/a')}",
        '  captured at         ' + (f'{t_c:.2f} s' if math.isfinite(t_c) else 'never')
        + ' (from the first command)',
        f"  |d| after capture   RMS {summary['rms_d_after_capture_m']:.3f} m, "
        f"max {summary['max_d_after_capture_m']:.3f} m",
        f"  steady RMS d        {summary['steady_rms_d_m']:.3f} m (from capture + "
        f"{summary['settle_s']:g} s)",
        f"  roll-command rate   RMS {math.degrees(summary['roll_rate_rms_rad_s']):.1f} deg/s "
        f"whole run, {math.degrees(summary['steady_roll_rate_rms_rad_s']):.1f} deg/s steady",
        f"  solve time          median {_ms(summary['solve_time_median_s'])}, "
        f"p99 {_ms(summary['solve_time_p99_s'])}",
        f"  latency             state to command median {_ms(summary['latency_median_s'])}, "
        f"p99 {_ms(summary['latency_p99_s'])}",
    ]
    return '\n'.join(lines)


def render(trajectory, out_dir, name, capture=CaptureParams(), latency=None):
    """Print the summary of ``trajectory`` and write ``out_dir/<name stem>.png``."""
    summary = summarize(trajectory, capture, latency)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    png = run_report_figure(out / (Path(name).stem + '.png'), trajectory, capture,
                            title=f'Closed loop: {Path(name).name} (time from the first '
                                  'command)')
    print(format_summary(summary, Path(name).name))
    print(f'  figure              {png}')
    return summary, png
