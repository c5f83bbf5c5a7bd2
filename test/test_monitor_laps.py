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
Mode auto is never much worse than K_GL: the laws compared on the same stretches (issue 38).

The monitor alone (kite_mpc.monitor, kite_mpc.lap_tracking) on a synthetic flight: the law
that flies is the monitor's verdict (mode auto), each law's d a function of where the kite
is on a closed path of LENGTH (a lap of 40 s: longer than the tracking window), the
predictions exact up to a constant heading error (no prediction test trips by itself).
"""

from dataclasses import replace
import math

import numpy as np
import pytest

from kite_mpc.mpc import MpcParams
from kite_mpc.monitor import BACKOFF, ModelMonitor

L0 = 20.0           # [m]
DT = 0.05           # [s]
V = 25.0            # [m/s]
LENGTH = 1000.0     # [m] a lap of 40 s
LAP = LENGTH / V    # [s]


def halves(easy, hard):
    """Return d(s) [m]: ``easy`` on the first half of the lap, ``hard`` on the second."""
    return lambda s: np.where(np.mod(s, LENGTH) < 0.5 * LENGTH, easy, hard)


#: K_GL: 1 m on the easy half of the eight, 4 m on the hard one
KGL = halves(1.0, 4.0)
#: an MPC worse than K_GL on the same stretches (RMS 1.10x over a lap), never worse than
#: K_GL's RMS over the hard half (4 m x 1.05): two windows at different places miss it
WORSE = halves(2.0, 4.1)
#: an MPC better everywhere (0.7x)
BETTER = halves(0.7, 2.8)


class Flight:
    """The monitor with the law it chooses flown (auto); K_GL first in mode guidance."""

    def __init__(self, **changes):
        self.params = replace(MpcParams(), **changes)
        self.h = self.params.horizon / self.params.intervals
        self.monitor = ModelMonitor(self.params, L0, DT, self.h)
        self.t = 0.0
        self.offset = 0.05              # [rad] the model's heading error (both laws)

    def fly(self, seconds, mpc=WORSE, guidance=False, burst=None, until_trip=False,
            mpc_offset=None):
        """
        Fly ``seconds`` (or until the monitor trips); return the laws flown per tick.

        ``mpc_offset`` [rad]: the model's heading error while the MPC flies (None: as K_GL's).
        """
        laws = []
        grid = np.arange(self.params.intervals + 1) * self.h
        for _ in range(int(round(seconds / DT))):
            law = 'guidance' if guidance or self.monitor.tripped else 'mpc'
            d_of = KGL if law == 'guidance' else mpc

            def d_at(t):
                d = d_of(V * t)
                if burst is not None and law == 'mpc':      # (start, duration, amplitude)
                    x = np.clip((t - burst[0]) / burst[1], 0.0, 1.0)
                    d = d + burst[2] * np.sin(math.pi * x) ** 2
                return d
            offset = self.offset if law == 'guidance' or mpc_offset is None else mpc_offset
            rows = np.column_stack([d_at(self.t + grid), np.full(grid.size, offset)])
            s = math.fmod(V * self.t, LENGTH)
            self.monitor.observe(float(d_at(self.t)), 0.0, V, rows, law, s, LENGTH)
            laws.append(law)
            self.t += DT
            if until_trip and self.monitor.tripped:
                break
        return laws


def first(laws, law):
    """Return the time [s] of the first tick of ``law`` (inf: none)."""
    return next((k * DT for k, x in enumerate(laws) if x == law), math.inf)


def test_auto_hands_over_within_a_lap_from_an_mpc_worse_on_the_same_stretches():
    """The two windows of the monitor before compare places: it kept this MPC for ever."""
    flight = Flight()
    flight.fly(LAP, guidance=True)                  # K_GL's lap (mode guidance)
    laws = flight.fly(3.0 * LAP, until_trip=True)   # then auto
    assert len(laws) * DT <= LAP                    # handed over within a lap
    assert flight.monitor.trips == 1
    values = flight.monitor.values()                # the comparison that tripped
    assert values['monitor_lap_ratio'] > 1.05 and values['monitor_losses'] == 1
    assert values['monitor_stretches'] in ('10/20', '11/20')    # half a lap compared
    assert flight.fly(2.0 * LAP).count('mpc') == 0  # no evidence: no return (yet)


def test_a_burst_is_not_a_loss_a_lasting_one_is():
    flight = Flight()
    flight.fly(LAP, guidance=True)
    # a gust: 11 m for 3 s (7 % of a lap) on the hard half of the MPC's second lap
    gust = (flight.t + 1.6 * LAP, 3.0, 11.0)
    laws = flight.fly(3.0 * LAP, mpc=BETTER, burst=gust)
    assert 'guidance' not in laws and flight.monitor.trips == 0
    lap = flight.monitor._lap
    ratio, trimmed, compared, dropped = lap.compare(1.05)
    assert compared == 20
    # the gust was seen (the untrimmed ratio over the lap it was in was above the bound)
    flight = Flight()
    flight.fly(LAP, guidance=True)
    flight.fly(1.6 * LAP + 4.0, mpc=BETTER, burst=(flight.t + 1.6 * LAP, 3.0, 11.0))
    assert flight.monitor._lap.ratio > 1.05 and not flight.monitor.tripped
    # the same excess every lap on one stretch (a persistent loss) trips
    flight = Flight()
    flight.fly(LAP, guidance=True)
    start = flight.t
    laws = []
    for lap_ in range(4):
        laws += flight.fly(LAP, mpc=BETTER, burst=(start + (lap_ + 0.6) * LAP, 3.0, 11.0))
        if flight.monitor.tripped:
            break
    assert flight.monitor.trips == 1
    assert first(laws, 'guidance') <= 2.5 * LAP


@pytest.mark.parametrize('improves', [False, True])
def test_the_return_after_a_loss_needs_evidence(improves):
    hold = 10.0
    flight = Flight(monitor_hold=hold)
    flight.fly(LAP, guidance=True)
    assert len(flight.fly(LAP, until_trip=True)) * DT <= LAP
    if improves:                    # the model predicts K_GL better now (it has learned)
        flight.offset = 0.02
    laws = flight.fly(BACKOFF * hold + 2.0 * LAP, mpc=BETTER)
    back = first(laws, 'mpc')       # [s] since the trip
    p = flight.params
    if improves:
        assert back <= hold + p.monitor_lead + p.monitor_window + 1.0
    else:               # no evidence: a retry only after the hold x BACKOFF
        assert BACKOFF * hold - 1.0 <= back <= BACKOFF * hold + LAP
    assert flight.monitor.returns == 1


def test_the_step_feeds_the_path_position_to_the_monitor():
    """No wiring of the caller's own: the node and evaluate give on_path, the step uses it."""
    from types import SimpleNamespace
    from kite_mpc import local_model as lm
    from kite_mpc.mpc import MpcController, OnPath
    kite = lm.KiteParams()
    path = SimpleNamespace(length=LENGTH)
    with MpcController(MpcParams(mode='guidance'), kite, L0, DT) as ctrl:
        for k in range(int(0.5 * LAP / DT)):            # half a lap of K_GL
            ctrl.step(1.0, 0.0, V, kite.lift_force(V), 1.0,
                      on_path=OnPath(path, math.fmod(V * k * DT, LENGTH)))
        lap = ctrl.monitor._lap
        assert lap.in_use and lap.progress == pytest.approx(V * (k * DT), rel=1e-6)
        reference = lap.reference()
        assert np.count_nonzero(np.isfinite(reference)) == 10
        assert np.nanmax(np.abs(reference - (1.0 / L0) ** 2)) < 1e-12


def test_auto_flies_k_gl_while_the_learned_correction_is_unsure():
    """A gust the learned profile does not describe: K_GL, until the kite flies as learned."""
    from kite_mpc.mpc import FallbackReason
    from kite_mpc.mpc_inputs import OnPath
    from test_learning import _controller, _Path, ABAR, DT as DT_L, fly_synthetic
    from test_learning import LENGTH as LENGTH_L, V as V_L

    def gust(learner, start):           # 3 s of an unexplained turn (as the gate's test)
        for k in range(60):
            learner.observe(start + k * DT_L, V_L * DT_L * k, 0.0, 0.01 * k, V_L, 0.0, 0.0,
                            ABAR, LENGTH_L)

    for mode in ('auto', 'mpc'):
        with _controller(True, mode=mode) as mpc:
            mpc.monitor.tripped = False     # (with learning a run starts handed over)
            lift = mpc.kite.lift_force(V_L)

            def step(stamp):
                return mpc.step(0.0, 0.0, V_L, lift, None,
                                on_path=OnPath(_Path, 10.0, stamp=stamp, curvature=0.0))
            fly_synthetic(mpc.learner, 40.0)
            assert mpc.learner.confident and step(100.0).law == 'mpc'
            gust(mpc.learner, 1000.0)
            assert not mpc.learner.confident and mpc.learner.covered
            unsure = step(1000.0 + 60 * DT_L)
            if mode == 'auto':
                assert unsure.law == 'guidance'
                assert unsure.reason is FallbackReason.MODEL_MISMATCH
            else:   # mode mpc: the MPC whenever it passes (it solved; on the path with the
                # correction off its answer may be no better than K_GL's: not its business)
                assert unsure.reason in (None, FallbackReason.NOT_BETTER), unsure.reason
                assert unsure.iterations >= 0
            fly_synthetic(mpc.learner, 20.0, start=2000.0)
            assert mpc.learner.confident and step(3000.0).law == 'mpc'


@pytest.mark.parametrize('gross', [True, False])
def test_with_learning_a_gross_relapse_backs_off_a_loss_does_not(gross):
    """Learning on: an MPC that goes grossly wrong again soon after a return waits longer."""
    from kite_mpc.residual import LearningParams
    hold = 10.0
    flight = Flight(monitor_hold=hold, learning=replace(LearningParams(), enabled=True))
    monitor = flight.monitor
    # gross: the MPC's predictions 10 x K_GL's heading error; else a tracking loss only
    offset = 0.5 if gross else None

    def until(done, seconds):
        for _ in range(int(round(seconds / DT))):
            if done():
                break
            flight.fly(DT, mpc_offset=offset)
        assert done()
    assert monitor.start_handed_over and monitor.tripped        # K_GL while it learns
    until(lambda: not monitor.tripped, hold + 3.0 * LAP)        # the first return
    until(lambda: monitor.tripped, 3.0 * LAP)
    assert monitor.trips == 1 and monitor.current_hold == hold  # (no relapse yet)
    until(lambda: not monitor.tripped, BACKOFF * hold + 3.0 * LAP)
    until(lambda: monitor.tripped, 3.0 * LAP)                   # soon after the return
    assert monitor.trips == 2
    # gross again: a relapse, the hold x BACKOFF; a tracking loss with the model right is
    # not one (with learning the model changes as it learns; the loss's own evidence rule
    # holds the return)
    assert monitor.current_hold == (BACKOFF * hold if gross else hold)
