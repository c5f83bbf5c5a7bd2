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

"""mpc.trigger locked: the shift of the tick grid that puts the ticks after the guidance."""

import math

from kite_mpc.nodes.phase_lock import MAX_STEP, PhaseLock
import numpy as np
import pytest

DELTA = 0.05
NS = 1_000_000_000


def _arrivals(period, phase, n=64, jitter=0.0, late_every=0, seed=0):
    rng = np.random.default_rng(seed)
    t = 100.0 + phase + np.arange(n) * period + rng.uniform(0.0, jitter, n)
    if late_every:
        t[::late_every] += 0.4 * period      # a stalled delivery now and then
    return (t * NS).astype(np.int64)


def _lock(arrivals, margin=0.002, max_step=math.inf):
    """Return a PhaseLock fed ``arrivals`` (by default its shifts made at once)."""
    lock = PhaseLock(DELTA, margin, max_step=max_step)
    for a in arrivals:
        lock.add(a)
    return lock


def _lags(arrivals, ticks):
    """Return, per tick, the time since the newest arrival before it [s]."""
    i = np.searchsorted(arrivals, ticks) - 1
    return (ticks - arrivals[i]) * 1e-9


@pytest.mark.parametrize('period, pattern', [(0.02, 0.01), (0.05, 0.05), (0.01, 0.01),
                                             (0.025, 0.025), (0.1 / 3, 0.05 / 3)])
@pytest.mark.parametrize('phase', [0.0, 0.0031, 0.0077, 0.0149])
def test_the_shifted_grid_ticks_margin_after_the_arrivals(period, pattern, phase):
    arrivals = _arrivals(period, phase, jitter=0.0003)
    grid = int((arrivals[-1] * 1e-9 + 0.013) * NS)        # the next tick of some grid
    lock = _lock(arrivals)
    shift = lock.shift(grid)
    assert lock.status == 'locked' and lock.stream_period == pytest.approx(period, abs=5e-4)
    grid += int(round((shift or 0.0) * NS))
    assert abs(shift or 0.0) <= 0.5 * pattern + 1e-9
    # on the new grid every tick's newest guidance is margin (+ a multiple of the
    # pattern) old, and the grid needs no further shift
    ticks = grid - np.arange(1, 20)[::-1] * int(DELTA * NS)
    lag = np.mod(_lags(arrivals, ticks) - 0.002, pattern)
    assert np.all((lag < 0.0013) | (lag > pattern - 0.0013)), lag
    assert lock.shift(grid) is None and lock.lag == pytest.approx(0.002, abs=1.3e-3)


def test_at_50_hz_guidance_the_ticks_see_fresh_and_10_ms_old_guidance_in_turn():
    arrivals = _arrivals(0.02, 0.0123, jitter=0.0003)
    grid = int((arrivals[-1] * 1e-9 + 0.001) * NS)
    grid += int(round((_lock(arrivals).shift(grid) or 0.0) * NS))
    lags = _lags(arrivals, grid - np.arange(1, 21)[::-1] * int(DELTA * NS))
    assert np.allclose(np.sort(lags)[:10], 0.002, atol=1.3e-3)
    assert np.allclose(np.sort(lags)[10:], 0.012, atol=1.3e-3)


def test_stalled_deliveries_do_not_move_the_lock():
    clean, stalled = _arrivals(0.02, 0.004), _arrivals(0.02, 0.004, late_every=16)
    grid = int(101.0 * NS)
    assert _lock(stalled).shift(grid) == pytest.approx(_lock(clean).shift(grid), abs=3e-4)


@pytest.mark.parametrize('arrivals, status', [
    (_arrivals(0.0237, 0.0), 'not commensurate'),
    (_arrivals(0.02, 0.0)[:10], 'waiting'),
    (np.sort(_arrivals(0.02, 0.0, jitter=0.03)), 'irregular'),
])
def test_no_shift_without_a_lockable_stream(arrivals, status):
    lock = _lock(arrivals)
    assert lock.shift(int(101.0 * NS)) is None and status in lock.status


def test_the_ticks_lateness_is_taken_into_account():
    arrivals = _arrivals(0.02, 0.004)
    grid = int(101.0 * NS)
    on_time, late = _lock(arrivals), _lock(arrivals)
    for _ in range(20):
        late.tick(0.0015)
    assert late.lateness == pytest.approx(0.0015)
    # callbacks 1.5 ms after the grid point: the grid goes 1.5 ms earlier (modulo 10 ms)
    moved = late.shift(grid) - on_time.shift(grid)
    assert math.remainder(moved + 0.0015, 0.01) == pytest.approx(0.0, abs=1e-9)


def test_a_lag_error_within_the_scatter_of_the_ticks_lateness_is_not_chased():
    # the ticks land 1.5 ms later after the arrivals than the margin asks: a timer whose
    # lateness is steady shifts the grid; one whose lateness scatters by +-4 ms about the
    # same median (a loaded machine) does not: scheduling moves every tick by more
    arrivals = _arrivals(0.02, 0.0)
    lateness = 0.003
    grid = int((101.0 + 0.0035 - lateness) * NS)
    steady, loaded = _lock(arrivals), _lock(arrivals)
    for offset in np.tile([-0.004, 0.004], 10):
        steady.tick(lateness)
        loaded.tick(lateness + offset)
    assert steady.lateness == loaded.lateness == pytest.approx(lateness)
    assert steady.scatter == 0.0 and loaded.scatter == pytest.approx(0.008)
    assert steady.shift(grid) == pytest.approx(-0.0015, abs=1e-4)
    assert loaded.shift(grid) is None and loaded.status == 'locked'
    assert loaded.lag == pytest.approx(steady.lag)


def test_a_delivery_delay_with_a_pattern_or_a_lost_message_does_not_bias_the_period():
    arrivals = _arrivals(0.02, 0.004)
    arrivals += np.tile(np.array([0, 400, 800, 1200, 0]) * 1000, 13)[:arrivals.size]  # [ns]
    arrivals = np.delete(arrivals, 30)                      # and one message lost
    lock = _lock(arrivals)
    assert np.median(np.diff(arrivals)) * 1e-9 == pytest.approx(0.0204)   # biased
    assert lock.shift(int(101.0 * NS)) is not None or lock.status == 'locked'
    assert lock.status == 'locked' and lock.stream_period == pytest.approx(0.02, abs=5e-5)


def _loaded(period, n=64, seed=0):
    """
    Return the arrivals of a feed on an exact grid through a loaded machine.

    Delays of a few ms, and stalls of 30-60 ms after which the held messages come at once.
    """
    rng = np.random.default_rng(seed)
    t = 100.0 + np.arange(n) * period + rng.exponential(0.002, n)
    for start in rng.choice(n - 4, 4, replace=False):
        end = t[start] + rng.uniform(0.03, 0.06)
        held = (t >= t[start]) & (t < end)
        t[held] = end + rng.uniform(0.0, 0.0005, held.sum())
    return (np.sort(t) * NS).astype(np.int64)


@pytest.mark.parametrize('seed', range(6))
def test_a_regular_feed_through_a_loaded_machine_still_locks_at_its_period(seed):
    # delays and stalls make long intervals and bursts of short ones, not a slower feed
    lock = _lock(_loaded(0.02, seed=seed))
    lock.shift(int(101.5 * NS))
    assert lock.status == 'locked', lock.status
    assert lock.stream_period == pytest.approx(0.02, rel=3e-3)


def test_with_the_shipped_rates_every_locked_tick_answers_fresh_guidance():
    # the shipped kite state rate is a multiple of 1 / delta: the locked grid puts every
    # tick margin after fresh guidance (at 50 Hz every other tick answers a state 10 ms
    # older: state-to-command p50 17 ms instead of 8, docs/benchmarks.md)
    from kite_mpc.nodes import parameters as params
    shipped = params.load_yaml_values(params.default_params_file())
    delta, margin = shipped['mpc.sample_period'], shipped['mpc.lock_margin']
    rate = shipped['plant.publish_rate']
    arrivals = _arrivals(1.0 / rate, 0.0071, jitter=0.0003)
    lock = PhaseLock(delta, margin)
    for a in arrivals:
        lock.add(a)
    grid = int((arrivals[-1] * 1e-9 + 0.001) * NS)
    grid = _settle(lock, grid)
    assert lock.status == 'locked'
    lags = _lags(arrivals, grid - np.arange(1, 21)[::-1] * int(delta * NS))
    assert np.allclose(lags, margin, atol=1.3e-3), lags


def _settle(lock, grid, calls=10):
    """Apply ``lock``'s shifts to ``grid`` [ns] until it needs none; return the grid."""
    for _ in range(calls):
        shift = lock.shift(grid)
        if shift is None:
            return grid
        assert abs(shift) <= lock.max_step + 1e-12
        grid += int(round(shift * NS))
    raise AssertionError(f'no lock after {calls} shifts')


@pytest.mark.parametrize('period, ahead', [(0.025, 0.0145), (0.025, 0.0031), (0.05, 0.013),
                                           (0.02, 0.0049)])
def test_a_large_shift_is_made_in_steps_that_keep_every_interval_near_delta(period, ahead):
    # a 40 Hz stream's pattern is 25 ms long: up to 12.5 ms to move, at most MAX_STEP at a
    # time (no interval more than that off delta), to where the one-shot shift goes
    arrivals = _arrivals(period, 0.0, jitter=0.0003)
    grid = int((arrivals[-1] * 1e-9 + ahead) * NS)
    once = _lock(arrivals).shift(grid) or 0.0
    stepped = PhaseLock(DELTA, 0.002)
    for a in arrivals:
        stepped.add(a)
    assert stepped.max_step == MAX_STEP
    moved = (_settle(stepped, grid) - grid) * 1e-9
    assert moved == pytest.approx(once, abs=1.1e-3)      # within the deadband


@pytest.mark.parametrize('late', [0.6, 0.8])
def test_runs_of_late_deliveries_are_not_read_as_lost_messages(late):
    # a receiver stall that delays three messages in a row by 12-16 ms (not bunched),
    # twice in the window: counted as lost messages, a 20 ms feed read as 19.5 ms and the
    # lock said 'not commensurate' (test_nodes_mpc_policy, beside two busy processes)
    t = _arrivals(0.02, 0.0, jitter=0.0003, seed=2).astype(float)
    for k in (10, 28):
        t[k:k + 3] += late * 0.02 * NS
    lock = _lock(np.sort(t).astype(np.int64))
    lock.shift(int(t[-1]) + int(0.013 * NS))
    assert lock.status == 'locked', lock.status
    assert lock.stream_period == pytest.approx(0.02, abs=5e-5)
    # messages really lost: every later arrival stays shifted, still read right
    lost = np.delete(_arrivals(0.02, 0.0, n=70, jitter=0.0003), [10, 11, 30, 31, 32, 50])
    lock = _lock(lost[:64])
    lock.shift(int(lost[63]) + int(0.013 * NS))
    assert lock.status == 'locked' and lock.stream_period == pytest.approx(0.02, abs=5e-5)
