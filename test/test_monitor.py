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

"""mpc.mode (guidance | mpc | auto) and the model-mismatch monitor (kite_mpc.monitor)."""

from dataclasses import replace
import math

import numpy as np
import pytest

from kite_mpc import local_model as lm
from kite_mpc.mpc import FallbackReason, LIVE_FIELDS, MODES, MpcController, MpcParams

KITE = lm.KiteParams()
L0 = 20.0            # [m] config/kite_mpc.yaml
DELTA = 0.05         # [s]
BUDGET = 2.0         # [s] generous: these tests are not about time
V = 25.0             # [m/s]


class FakeLogger:
    """Collects the monitor's log lines by level."""

    def __init__(self):
        self.lines = {'warning': [], 'info': []}

    def warning(self, text):
        self.lines['warning'].append(text)

    def info(self, text):
        self.lines['info'].append(text)


@pytest.fixture(scope='module')
def controller():
    """Return the shipped MpcController (mode auto), built once for the module."""
    ctrl = MpcController(MpcParams(), KITE, L0, DELTA)
    yield ctrl
    ctrl.close()


class LocalKite:
    """
    The OCP's own local model (eq. 10) flown with the command held over delta.

    ``gain`` scales the lateral acceleration the kite really gets (1: the model's kite;
    2: a kite that turns twice as hard, e.g. half the mass), ``dead_time`` [s] delays the
    command (a multiple of the inner step), ``side`` [m/s^2] is a steady side force.
    """

    SUBSTEPS = 10

    def __init__(self, d=15.0, eta2=0.3, gain=1.0, dead_time=0.0, side=0.0):
        self.d, self.eta2 = d, eta2
        self.gain, self.side = gain, side
        self.set_dead_time(dead_time)

    def set_dead_time(self, dead_time):
        n = int(round(dead_time / (DELTA / self.SUBSTEPS)))
        self.queue = [0.0] * n

    def advance(self, accel):
        h = DELTA / self.SUBSTEPS
        for _ in range(self.SUBSTEPS):
            self.queue.append(accel)
            a = self.queue.pop(0)
            self.d += V * math.sin(self.eta2) * h
            self.eta2 -= (self.gain * a + self.side) / V * h
        self.eta2 = float(lm.wrap_angle(self.eta2))


def fly(ctrl, kite, steps):
    """Fly ``kite`` with ``ctrl``; return the results."""
    lift = KITE.lift_force(V)
    out = []
    for _ in range(steps):
        r = ctrl.step(kite.d, kite.eta2, V, lift, BUDGET)
        out.append(r)
        kite.advance(r.accel)
    return out


# -- modes ------------------------------------------------------------------------------

def test_every_mode_is_a_parameter_value_and_live():
    assert MODES == ('guidance', 'mpc', 'auto') and MpcParams().mode == 'auto'
    assert 'mode' in LIVE_FIELDS
    with pytest.raises(ValueError, match='mode must be one of'):
        MpcParams(mode='manual')


def test_guidance_mode_sends_k_gl_every_tick_without_solving(controller):
    controller.reset(monitor=True)
    controller.mode = 'guidance'
    try:
        results = fly(controller, LocalKite(d=30.0, eta2=0.5), 40)
    finally:
        controller.mode = 'auto'
    for r in results:
        assert r.law == 'guidance' and r.reason is FallbackReason.MODE
        assert r.roll == r.guidance_roll and r.iterations == -1
        assert math.isnan(r.solve_time) and np.all(r.controls == 0.0)
        assert np.all(np.isfinite(r.predicted))         # the model's rollout of K_GL


def test_mode_change_at_run_time_takes_effect_at_the_next_step(controller):
    controller.reset(monitor=True)
    kite = LocalKite(d=30.0, eta2=0.5)
    laws = []
    for mode in ('mpc', 'guidance', 'auto', 'guidance', 'mpc'):
        controller.mode = mode
        assert controller.mode == mode and controller.params.mode == mode
        r = fly(controller, kite, 1)[0]
        laws.append((r.law, r.reason))
    controller.mode = 'auto'
    assert laws == [('mpc', None), ('guidance', FallbackReason.MODE), ('mpc', None),
                    ('guidance', FallbackReason.MODE), ('mpc', None)]


def test_invalid_mode_is_refused_and_nothing_changes(controller):
    controller.mode = 'mpc'
    for bad in ('manual', '', 'AUTO', None):
        with pytest.raises(ValueError):
            controller.mode = bad
        assert controller.mode == 'mpc' and controller.params.mode == 'mpc'
    controller.mode = 'auto'


def test_retune_takes_only_the_live_fields(controller):
    before = controller.params
    controller.retune(replace(before, mode='guidance', monitor_bound=0.3, horizon=5.0))
    try:
        assert controller.mode == 'guidance' and controller.monitor.bound == 0.3
        assert controller.params.horizon == before.horizon      # needs a new controller
    finally:
        controller.retune(before)
    assert controller.params == before
