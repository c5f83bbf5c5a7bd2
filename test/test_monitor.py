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
    command (a multiple of the inner step), and a side acceleration of ``side`` [m/s^2]
    amplitude and a 4 s period (gusts, the path's turns) keeps the kite off the path so
    that the steady RMS d of either law is not zero.
    """

    SUBSTEPS = 10
    SIDE_PERIOD = 4.0    # [s]

    def __init__(self, d=15.0, eta2=0.3, gain=1.0, dead_time=0.0, side=3.0):
        self.d, self.eta2, self.t = d, eta2, 0.0
        self.gain, self.side = gain, side
        self.set_dead_time(dead_time)

    def set_dead_time(self, dead_time):
        """Delay the commands by ``dead_time`` [s] from now on (the queue keeps the last)."""
        n = int(round(dead_time / (DELTA / self.SUBSTEPS)))
        last = self.queue[-1] if getattr(self, 'queue', None) else 0.0
        self.queue = [last] * n

    def advance(self, accel):
        """Fly one sampling period with the lateral acceleration ``accel`` [m/s^2] commanded."""
        h = DELTA / self.SUBSTEPS
        side = self.side * math.sin(2.0 * math.pi * self.t / self.SIDE_PERIOD)
        for _ in range(self.SUBSTEPS):
            self.queue.append(accel)
            a = self.queue.pop(0)
            self.d += V * math.sin(self.eta2) * h
            self.eta2 -= (self.gain * a + side) / V * h
        self.eta2 = float(lm.wrap_angle(self.eta2))
        self.t += DELTA


def fly(ctrl, kite, steps):
    """Fly ``kite`` with ``ctrl``; return the results and the d after each step [m]."""
    lift = KITE.lift_force(V)
    out, ds = [], []
    for _ in range(steps):
        r = ctrl.step(kite.d, kite.eta2, V, lift, BUDGET)
        out.append(r)
        kite.advance(r.accel)
        ds.append(kite.d)
    return out, np.array(ds)


def rms(x):
    """Return the root mean square of x."""
    return float(np.sqrt(np.mean(np.square(x))))


#: a kite the model gets wrong where it matters: it turns twice as hard as the model says,
#: 0.15 s after the command (the MPC's sharp commands then chatter: ~5x K_GL's RMS d);
#: the model still predicts the smooth K_GL well (its reference error ~0.01)
WRONG = dict(gain=2.0, dead_time=0.15)
#: wronger: 3x as hard, 0.2 s late: the model mispredicts K_GL too (reference ~0.9)
WRONGER = dict(gain=3.0, dead_time=0.2)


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
        results, _ = fly(controller, LocalKite(d=30.0, eta2=0.5), 40)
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
        r = fly(controller, kite, 1)[0][0]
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


# -- the monitor ----------------------------------------------------------------------------

def monitored(logger=None, **changes):
    """Return a shipped MpcController with MpcParams changes and the monitor's logger."""
    ctrl = MpcController(replace(MpcParams(), **changes), KITE, L0, DELTA)
    if logger is not None:
        ctrl.monitor.logger = logger
    return ctrl


def test_monitor_never_trips_on_the_paper_plant_over_a_whole_run():
    from kite_mpc.evaluation import controllers as ctl
    from kite_mpc.evaluation import scenarios as sc
    setup = sc.load_setup()
    assert setup.mpc.mode == 'auto'                  # the shipped configuration
    # learning off: with it a run starts handed over (test_learning.py's monitor tests)
    mpc = replace(setup.mpc, learning=replace(setup.mpc.learning, enabled=False))
    scenario = sc.scenarios_by_name(['eight_paper'], duration=30.0)[0]
    adapter = ctl.make_controller('mpc_strict', setup.kite, setup.lookahead,
                                  setup.sample_period, setup.budget, mpc_params=mpc)
    mismatch = []
    command = adapter.command

    def recording(obs):
        dec = command(obs)
        mismatch.append(adapter._mpc.monitor.mismatch)
        return dec
    adapter.command = recording
    try:
        tr = sc.simulate(setup, scenario, adapter)
        monitor = adapter._mpc.monitor
        assert monitor.trips == 0 and not monitor.tripped
        assert 'model_mismatch' not in set(tr.reason)
        judged = np.array(mismatch)[np.isfinite(mismatch)]
        assert judged.size > 0.5 * len(mismatch)       # it did judge most of the run
        assert judged.max() < monitor.bound / 3.0       # and far from tripping
    finally:
        adapter.close()


def test_monitor_never_trips_on_the_local_model_itself():
    logger = FakeLogger()
    with monitored(logger) as ctrl:
        results, _ = fly(ctrl, LocalKite(), 600)
        assert ctrl.monitor.trips == 0 and not logger.lines['warning']
        assert all(r.law == 'mpc' for r in results[-400:])
        assert ctrl.monitor.mismatch < 0.1 * ctrl.monitor.bound


def test_wrong_kite_trips_within_bounded_time_then_tracks_like_k_gl():
    steps, tail = 1200, slice(600, None)          # 60 s; judged over the last 30 s
    logger = FakeLogger()
    with monitored(logger) as ctrl:
        results, d_auto = fly(ctrl, LocalKite(**WRONG), steps)
        laws = [r.law for r in results]
        first = next(k for k, r in enumerate(results)
                     if r.reason is FallbackReason.MODEL_MISMATCH)
        lead_and_window = ctrl.params.monitor_lead + ctrl.params.monitor_window
        assert first * DELTA <= lead_and_window + 3.0    # bounded: a window and a bit
        assert ctrl.monitor.trips >= 1 and laws[:first].count('mpc') >= 0.9 * first
    with monitored(mode='guidance') as ctrl:
        _, d_kgl = fly(ctrl, LocalKite(**WRONG), steps)
    with monitored(mode='mpc') as ctrl:              # what the monitor saves us from
        _, d_mpc = fly(ctrl, LocalKite(**WRONG), steps)
    assert rms(d_mpc[tail]) > 2.0 * rms(d_kgl[tail])
    assert rms(d_auto[tail]) <= 1.05 * rms(d_kgl[tail])
    assert len(logger.lines['warning']) >= 1         # one per trip (counted: next test)


def test_monitor_returns_when_the_kite_is_its_model_again_logged_once_each():
    logger = FakeLogger()
    hold = 2.0
    with monitored(logger, monitor_hold=hold) as ctrl:
        kite = LocalKite(**WRONGER)
        results, _ = fly(ctrl, kite, 400)                       # 20 s of the wrong kite
        assert ctrl.monitor.tripped and ctrl.monitor.trips == 1  # no return while wrong
        assert ctrl.monitor.returns == 0 and ctrl.monitor.reference > ctrl.monitor.bound
        assert results[-1].reason is FallbackReason.MODEL_MISMATCH
        kite.gain = 1.0                                         # the model's kite again
        kite.set_dead_time(0.0)
        after, _ = fly(ctrl, kite, 400)
        back = next(k for k, r in enumerate(after) if r.law == 'mpc')
        p = ctrl.params
        assert back * DELTA <= max(hold, p.monitor_lead + p.monitor_window) + 2.0
        assert all(r.law == 'mpc' for r in after[back + 20:])
        assert (ctrl.monitor.trips, ctrl.monitor.returns) == (1, 1)
        assert len(logger.lines['warning']) == 1 and len(logger.lines['info']) == 1
        assert 'model mismatch' in logger.lines['warning'][0]
        assert 'mpc.monitor_bound' in logger.lines['warning'][0]
        assert 'MPC resumes' in logger.lines['info'][0]
        values = ctrl.monitor.values()
        assert values['monitor_trips'] == 1 and values['monitor_returns'] == 1
        assert values['monitor_state'] == 'ok'


def test_default_logger_is_python_logging(caplog):
    with monitored(monitor_hold=0.0) as ctrl:
        with caplog.at_level('INFO', logger='kite_mpc.monitor'):
            fly(ctrl, LocalKite(**WRONG), 300)
    trips = [r for r in caplog.records if r.levelname == 'WARNING']
    assert len(trips) == ctrl.monitor.trips >= 1
    assert all(r.name == 'kite_mpc.monitor' for r in caplog.records)


def test_mpc_mode_reports_the_trip_but_never_hands_over():
    logger = FakeLogger()
    with monitored(logger, mode='mpc') as ctrl:
        results, _ = fly(ctrl, LocalKite(**WRONG), 300)
    assert ctrl.monitor.trips == 1 and 'reported only' in logger.lines['warning'][0]
    assert not any(r.reason is FallbackReason.MODEL_MISMATCH for r in results)
    assert sum(r.law == 'mpc' for r in results) >= 0.9 * len(results)


def test_unrelated_states_are_discontinuities_not_a_mismatch(controller):
    controller.reset(monitor=True)
    rng = np.random.default_rng(3)
    for _ in range(200):                       # no reset in between: jumps of the state
        v = rng.uniform(15.0, 35.0)
        r = controller.step(rng.uniform(-60.0, 60.0), rng.uniform(-math.pi, math.pi), v,
                            KITE.lift_force(v), BUDGET)
        assert r.reason is not FallbackReason.MODEL_MISMATCH
    assert controller.monitor.trips == 0 and math.isnan(controller.monitor.mismatch)


def test_reset_keeps_the_verdict_and_a_new_run_clears_it():
    with monitored(FakeLogger()) as ctrl:
        fly(ctrl, LocalKite(**WRONG), 300)
        assert ctrl.monitor.tripped
        ctrl.reset()                              # e.g. after stale input: still handed over
        assert ctrl.monitor.tripped and ctrl.monitor.trips == 1
        r = fly(ctrl, LocalKite(), 1)[0][0]
        assert r.reason is FallbackReason.MODEL_MISMATCH
        ctrl.reset(monitor=True)                  # a new run (the evaluation's adapters)
        assert not ctrl.monitor.tripped and ctrl.monitor.trips == 0
        assert fly(ctrl, LocalKite(), 1)[0][0].law == 'mpc'


def test_invalid_monitor_parameters_are_refused():
    for bad in (dict(monitor_lead=0.0), dict(monitor_window=0.0), dict(monitor_bound=-1.0),
                dict(monitor_clear=0.0), dict(monitor_clear=1.5), dict(monitor_ratio=0.5),
                dict(monitor_hold=-1.0)):
        with pytest.raises(ValueError, match='monitor_'):
            MpcParams(**bad)


def test_live_parameters_need_no_rebuild_in_the_mpc_node():
    from kite_mpc.nodes import diagnostics as diag
    from kite_mpc.nodes import mpc_node
    from kite_mpc.nodes.parameter_table import LIVE, SPEC_BY_NAME
    from kite_mpc.residual import LIVE_FIELDS as LEARNING
    live = {'mpc.' + f for f in LIVE_FIELDS} | {'learning.' + f for f in LEARNING}
    assert live == mpc_node._live_mpc_names()
    assert not live & mpc_node._ocp_parameter_names()       # never a solver rebuild
    assert all(SPEC_BY_NAME[n].change == LIVE for n in live)
    assert diag.monitor_values(None) == {'monitor_state': 'none'}
    with monitored() as ctrl:
        assert set(diag.monitor_values(ctrl)) >= {'monitor_trips', 'monitor_returns',
                                                  'monitor_state', 'monitor_mismatch'}


#: run in a process of its own: an rclpy node in the test process leaves threads behind
#: that make later forks (flake8's workers) crash
_NODE_CHECK = """
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from kite_mpc.nodes import parameters as params
from kite_mpc.nodes.mpc_node import MpcNode
shipped = params.load_yaml_values(params.default_params_file())
context = Context()
rclpy.init(args=[], context=context)
node = MpcNode(context=context, namespace='/test_monitor_live',
               parameter_overrides=[Parameter(k, value=v) for k, v in shipped.items()])
ctrl = node._controller
assert ctrl.mode == 'auto'
def set_(name, value):
    return node.set_parameters([Parameter(name, value=value)])[0]
assert set_('mpc.mode', 'guidance').successful and ctrl.mode == 'guidance'
refused = set_('mpc.mode', 'bogus')
assert not refused.successful and 'mpc.mode' in refused.reason, refused.reason
assert ctrl.mode == 'guidance'
assert set_('mpc.monitor_bound', 0.5).successful and ctrl.monitor.bound == 0.5
assert not set_('mpc.monitor_ratio', 0.5).successful          # below its range
assert ctrl.monitor.ratio == 1.5
assert set_('mpc.mode', 'mpc').successful and ctrl.mode == 'mpc'
assert node._controller is ctrl and node._rebuilds == 0 and not node._building
published = []
node._diag_pub.publish = published.append           # what /diagnostics would carry
ctrl.monitor.trips, ctrl.monitor.returns = 3, 2
node._on_diagnostics()
values = {kv.key: kv.value for kv in published[-1].status[0].values}
assert (values['monitor_trips'], values['monitor_returns']) == ('3', '2'), values
# with learning on (shipped) a run starts handed over: K_GL flies while it learns
assert ctrl.monitor.start_handed_over == ctrl.params.learning.enabled
assert values['monitor_state'] == ('tripped' if ctrl.monitor.start_handed_over else 'ok')
assert 'monitor_mismatch' in values
node.close()
node.destroy_node()
rclpy.shutdown(context=context)
print('LIVE CHANGES OK')
"""


def test_ros_param_set_of_mode_and_monitor_reaches_the_running_controller_without_rebuild():
    """And the monitor's counts are in the node's /diagnostics."""
    import subprocess
    import sys
    run = subprocess.run([sys.executable, '-c', _NODE_CHECK], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0 and 'LIVE CHANGES OK' in run.stdout, run.stderr[-3000:]
