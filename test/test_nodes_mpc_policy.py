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
The installed ``mpc`` node alone, fed by guidance messages from the test over DDS.

No guidance yet -> nothing published, WARN. Fresh guidance -> a command every tick.
Guidance stops -> the stale policy: K_GL held for mpc.stale_hold, then a loiter roll, ERROR.
Malformed guidance -> rejected, counted, the node runs on.
"""

import math
import time

import loop_checks as checks
import numpy as np
import pytest
from ros_processes import diag_level, diag_values, Probe, RosProcess

from kite_mpc import local_model as lm
from kite_mpc.nodes import messages as msgs
from kite_mpc.nodes import parameters as params

pytestmark = pytest.mark.integration
NAMESPACE = '/it_mpc_alone'
_SHIPPED = params.load_yaml_values(params.default_params_file())
TIMEOUT, HOLD = _SHIPPED['mpc.state_timeout'], _SHIPPED['mpc.stale_hold']   # [s]
LOITER = _SHIPPED['mpc.stale_roll']   # [rad]


@pytest.fixture(scope='module')
def node(ros, tmp_path_factory):
    probe = Probe(NAMESPACE, floor_period=checks.DELTA)
    # the feeds are synthetic guidance (a state that does not move as any kite would): the
    # policy under test is the deadline's and the acceptance's, not the model monitor's
    # (mode auto would hand over to K_GL with model_mismatch; test_monitor.py tests that)
    process = RosProcess('mpc', NAMESPACE, params={'mpc.mode': 'mpc'},
                         log_dir=tmp_path_factory.mktemp('mpc_alone'))
    process.probe = probe
    try:
        yield process
    finally:
        process.stop()
        probe.close()


class _Output:
    """A GuidanceOutput made from the local model for a state (d, eta2) at speed v."""

    def __init__(self, d, eta2, speed=25.0):
        shipped = params.load_yaml_values(params.default_params_file())
        kite = params.kite_params(shipped)
        L0 = shipped['guidance.lookahead']
        self.d, self.eta2, self.speed = d, eta2, speed
        self.lift = kite.lift_force(speed)
        self.eta = float(lm.eta_from_eta2(d, eta2, L0))
        self.L1 = float(lm.l1_length(d, L0))
        self.eta_bar = float(lm.eta_bar(self.L1, speed, self.lift, kite.mass, kite.psi_max))
        self.region = int(lm.region(self.eta, self.eta_bar))
        self.a_s = float(lm.guidance_accel(d, eta2, speed, L0, self.lift, kite.mass,
                                           kite.psi_max))
        self.roll = float(lm.guidance_roll(d, eta2, speed, L0, self.lift, kite.mass,
                                           kite.psi_max))
        self.s_q = 0.0
        self.curvature = 0.0   # [1/m] the local model's straight path


def _feed(probe, out, duration, rate=50.0, phase=0.0):
    """
    Publish guidance for ``out`` stamped now, at ``rate``, for ``duration`` seconds.

    On the wall clock's grid of 1 / rate, offset by ``phase`` [s], as a kite driver's timer
    does (a loop that sleeps 1 / rate after each message runs slower, by how long the
    publication and the wake-up took, and drifts against the MPC's grid: the locked trigger
    would follow the drift).
    """
    clock = probe.node.get_clock()
    period = 1.0 / rate
    t = (math.floor(time.time() / period) + 1.0) * period + phase
    end = time.time() + duration
    while t < end:
        time.sleep(max(0.0, t - time.time()))
        probe.guidance_pub.publish(msgs.guidance_message(clock.now().nanoseconds, out))
        t += period


def _drifting_feed(probe, out, duration, rate):
    """Publish guidance for ``out`` every 1 / rate of sleep: its phase drifts over the grid."""
    clock = probe.node.get_clock()
    end = time.monotonic() + duration
    while time.monotonic() < end:
        probe.guidance_pub.publish(msgs.guidance_message(clock.now().nanoseconds, out))
        time.sleep(1.0 / rate)


def test_no_guidance_yet_means_no_command_and_a_warning(node):
    probe = node.probe
    status = probe.wait_for(lambda: probe.last_status('mpc'), 60.0)
    assert status is not None, node.output()
    time.sleep(1.0)
    status = probe.last_status('mpc', since=time.monotonic() - 1.5)
    assert diag_level(status) == 1 and 'no guidance' in status.message
    assert len(probe.roll) == 0


def test_fresh_guidance_gives_a_command_every_tick(node):
    probe = node.probe
    t0 = time.monotonic()
    _feed(probe, _Output(d=8.0, eta2=0.05), 3.0)
    rolls = [(t, v) for t, v in probe.rolls_since(t0 + 1.0) if t < t0 + 3.0]
    checks.check_window(probe, t0 + 1.0, t0 + 3.0)
    psi_max = params.kite_params(params.load_yaml_values(params.default_params_file())).psi_max
    assert all(abs(v) <= psi_max + 1e-12 for _, v in rolls)


def test_stale_guidance_holds_k_gl_then_loiters_in_the_same_turn_with_an_error(node):
    probe = node.probe
    out = _Output(d=-15.0, eta2=-0.1)
    _feed(probe, out, 1.0)
    t_last = time.monotonic()
    time.sleep(2.0)
    rolls = probe.rolls_since(t_last)
    checks.check_window(probe, t_last, t_last + 2.0)  # the rate goes on
    margin = 0.2   # [s] DDS delivery and scheduling at both ends (VM stalls up to ~0.26 s)
    start, end = t_last + TIMEOUT + margin, t_last + TIMEOUT + HOLD - margin
    hold = [v for t, v in rolls if start < t < end]
    loiter = [v for t, v in rolls if t > t_last + TIMEOUT + HOLD + margin]
    assert hold and all(v == pytest.approx(out.roll, abs=1e-12) for v in hold)
    assert out.roll != 0.0
    assert loiter and all(v == math.copysign(LOITER, out.roll) for v in loiter)
    t_check = time.monotonic()
    status = probe.wait_for(lambda: probe.last_status('mpc', since=t_check), 3.0)
    values = diag_values(status)
    assert diag_level(status) == 2 and 'stale' in status.message
    assert int(values['loiter_commands']) > 0 and int(values['hold_commands']) > 0
    assert int(values['fallback_stale']) >= len(hold) + len(loiter)


def test_fresh_guidance_after_stale_resumes_the_mpc(node):
    probe = node.probe
    t0 = time.monotonic()
    # 3 s of fresh input: the status checked below (period 1 s) is one sent after the
    # first second, while the input is still fresh
    _feed(probe, _Output(d=5.0, eta2=0.0), 3.0)
    rolls = [v for t, v in probe.rolls_since(t0 + 0.5)]
    assert rolls and all(abs(v) != LOITER for v in rolls)
    status = probe.last_status('mpc', since=t0 + 1.0)
    assert status is not None and diag_level(status) < 2, status


@pytest.mark.parametrize('mangle, code', [
    (lambda m: setattr(m, 'position', list(m.position[:-1])), 'wrong_length'),
    (lambda m: setattr(m, 'name', ['x'] + list(m.name[1:])), 'misnamed'),
    (lambda m: setattr(m, 'position', [math.nan] + list(m.position[1:])), 'non_finite'),
    (lambda m: setattr(m.header.stamp, 'sec', m.header.stamp.sec + 60), 'future_stamp'),
])
def test_malformed_guidance_is_rejected_counted_and_survived(node, mangle, code):
    probe = node.probe
    clock = probe.node.get_clock()
    key = f'guidance_rejected_{code}'
    t_before = time.monotonic()
    status = probe.wait_for(lambda: probe.last_status('mpc', since=t_before), 5.0)
    before = int(diag_values(status).get(key, 0))
    out = _Output(d=2.0, eta2=0.0)
    for _ in range(5):   # one per tick: the node keeps only the newest message (depth 1)
        m = msgs.guidance_message(clock.now().nanoseconds, out)
        mangle(m)
        probe.guidance_pub.publish(m)
        time.sleep(0.08)
    t0 = time.monotonic()

    def counted():
        s = probe.last_status('mpc', since=t0)
        # at least 3 of the 5: behind a VM stall of > 80 ms the depth-1 subscription keeps
        # only the newest message, so one can be overwritten before the node takes it
        return s is not None and int(diag_values(s).get(key, 0)) - before >= 3
    assert probe.wait_for(counted, 5.0), diag_values(probe.last_status('mpc'))
    assert node.alive()
    assert f'({code})' in node.output()   # the throttled log line names the reason


def test_out_of_order_and_repeated_stamps_are_rejected(node):
    probe = node.probe
    now = probe.node.get_clock().now().nanoseconds
    out = _Output(d=2.0, eta2=0.0)
    for stamp in (now, now, now - 10_000_000):
        probe.guidance_pub.publish(msgs.guidance_message(stamp, out))
        time.sleep(0.08)
    t0 = time.monotonic()

    def counted():
        s = probe.last_status('mpc', since=t0)
        v = diag_values(s) if s is not None else {}
        return (int(v.get('guidance_rejected_duplicate', 0)) >= 1
                and int(v.get('guidance_rejected_out_of_order', 0)) >= 1)
    assert probe.wait_for(counted, 5.0)


def test_missed_deadline_sends_the_guidance_nodes_k_gl_on_every_tick(node):
    probe = node.probe
    out = _Output(d=6.0, eta2=0.05)
    out.roll += 0.01   # K_GL of a curved path differs from the straight-path local model's
    (ok, reason), = probe.set_parameters('mpc', {'mpc.solve_budget': 1e-6})
    assert ok, reason
    try:
        t0 = time.monotonic()
        _feed(probe, out, 3.0)
    finally:
        (ok, reason), = probe.set_parameters('mpc', {'mpc.solve_budget': checks.SHIPPED_BUDGET})
        assert ok, reason
    rolls = [(t, v) for t, v in probe.rolls_since(t0 + 0.5) if t < t0 + 2.5]
    checks.check_window(probe, t0 + 0.5, t0 + 2.5)
    assert all(v == out.roll for _, v in rolls)
    status = probe.last_status('mpc', since=t0 + 1.5)
    values = diag_values(status)
    assert int(values['fallback_late']) >= len(rolls) and values['last_law'] == 'guidance'


def test_running_node_describes_its_parameters_with_unit_range_and_policy(node):
    d = node.probe.describe_parameters(
        'mpc', ['mpc.horizon', 'mpc.sample_period', 'mpc.solver', 'mpc.intervals'])
    assert '[s]' in d['mpc.horizon'].description
    rng = d['mpc.horizon'].floating_point_range[0]
    spec = params.SPEC_BY_NAME['mpc.horizon']
    assert (rng.from_value, rng.to_value) == pytest.approx((spec.low, spec.high))
    assert d['mpc.sample_period'].read_only
    assert 'fatrop' in d['mpc.solver'].additional_constraints
    assert d['mpc.intervals'].integer_range[0].from_value == 1


def test_failed_solver_rebuild_is_reverted_while_the_ticks_go_on(ros, tmp_path):
    """A rebuild that fails (injected: KITE_MPC_FAULT_INJECTION=rebuild) is reverted."""
    from kite_mpc.nodes.fault_injection import FAULT_INJECTION_ENV
    namespace = NAMESPACE + '_rebuild'
    probe = Probe(namespace, floor_period=checks.DELTA)
    node = RosProcess('mpc', namespace, log_dir=tmp_path, env={FAULT_INJECTION_ENV: 'rebuild'})
    try:
        end = time.monotonic() + 60.0     # the node starts: feed it until it answers
        while len(probe.roll) < 10 and time.monotonic() < end:
            _feed(probe, _Output(d=4.0, eta2=0.0), 0.5)
        checks.wait_for_commands(probe, timeout=0.0)
        status = probe.wait_for(lambda: probe.last_status('mpc'), 3.0)
        assert int(diag_values(status).get('solver_rebuild_failures', 0)) == 0
        t0 = time.monotonic()
        (ok, reason), = probe.set_parameters('mpc', {'mpc.intervals': 12, 'mpc.horizon': 1.5},
                                             atomically=True)
        assert ok, reason   # accepted: the build runs on its own thread
        _feed(probe, _Output(d=4.0, eta2=0.0), checks.RATE_WINDOW + 0.5)

        def reverted():
            values = probe.get_parameters('mpc', ['mpc.intervals', 'mpc.horizon'])
            return values == {k: _SHIPPED[k] for k in ('mpc.intervals', 'mpc.horizon')}
        assert probe.wait_for(reverted, 10.0, period=0.5), node.output()[-2000:]
        status = probe.wait_for(
            lambda: probe.last_status('mpc', since=time.monotonic() - 1.0), 3.0)
        assert int(diag_values(status)['solver_rebuild_failures']) == 1
        assert 'cannot rebuild the MPC' in node.output()
        checks.check_window(probe, t0 + 0.5, t0 + 0.5 + checks.RATE_WINDOW)
    finally:
        node.stop()
        probe.close()


def _fly_trigger(tmp_path, trigger, feed_rate):
    """Feed a lone mpc node guidance at feed_rate for 3 s, then none for 2 s."""
    namespace = f'{NAMESPACE}_{trigger}'
    probe = Probe(namespace, floor_period=checks.DELTA)
    record = tmp_path / f'{trigger}.csv'
    node = RosProcess('mpc', namespace, {'mpc.trigger': trigger, 'record_file': str(record)},
                      log_dir=tmp_path)
    try:
        end = time.monotonic() + 60.0
        while len(probe.roll) < 10 and time.monotonic() < end:
            _drifting_feed(probe, _Output(d=4.0, eta2=0.0), 0.5, feed_rate)
        t0 = time.monotonic()    # every phase of the feed against the MPC's grid in turn
        _drifting_feed(probe, _Output(d=4.0, eta2=0.0), 3.0, feed_rate)
        t1 = time.monotonic()
        time.sleep(2.0)                                         # no guidance: the watchdog
        t2 = time.monotonic()
        status = probe.wait_for(lambda: probe.last_status('mpc', t2), 3.0)
    finally:
        node.stop()
        probe.close()
    # one command per period while guidance comes faster than the MPC's rate (on the
    # guidance trigger up to its period off delta), and on the timer or watchdog after
    checks.check_window(probe, t0 + 0.5, t1, tolerance=checks.IRREGULAR + (
        1.0 / feed_rate if trigger == 'guidance' else 0.0))
    checks.check_window(probe, t1 + 0.5, t2)
    import csv
    with open(record, newline='') as handle:
        rows = [r for r in csv.DictReader(handle) if r['law'] in ('mpc', 'guidance')]
    ages = sorted(float(r['input_age']) for r in rows)
    return diag_values(status), ages[len(ages) // 2]


def test_guidance_trigger_answers_each_period_s_first_guidance_and_the_watchdog_the_rest(
        ros, tmp_path):
    """mpc.trigger guidance: a command right after fresh guidance, one per period."""
    feed = 50.0   # [Hz] guidance rate: on the timer the state is up to 20 ms older
    values, age_guidance = _fly_trigger(tmp_path, 'guidance', feed)
    assert values['trigger'] == 'guidance' and int(values['watchdog_ticks']) >= 30, values
    # while guidance flowed the watchdog was idle: it sent the no-guidance phase's only
    watchdog_sent = int(values['watchdog_ticks']) - int(values['ticks_without_guidance'])
    assert watchdog_sent <= 0.6 * int(values['published']), values
    values, age_timer = _fly_trigger(tmp_path, 'timer', feed)
    assert values['trigger'] == 'timer' and int(values['watchdog_ticks']) == 0
    # ticked by the guidance itself, the state is as old as its delivery; on the timer a
    # quarter of the feed period older at the median (half on average), on any machine
    assert age_guidance < age_timer - 0.25 / feed, (age_guidance, age_timer)


def test_locked_trigger_ticks_regularly_margin_after_the_guidance(ros, tmp_path):
    """mpc.trigger locked: the timer's phase follows 50 Hz guidance, its intervals stay delta."""
    namespace = f'{NAMESPACE}_locked'
    probe = Probe(namespace, floor_period=checks.DELTA)
    record = tmp_path / 'locked.csv'
    margin, out = _SHIPPED['mpc.lock_margin'], _Output(d=4.0, eta2=0.0)
    node = RosProcess('mpc', namespace, {'mpc.trigger': 'locked', 'record_file': str(record)},
                      log_dir=tmp_path)
    try:
        end = time.monotonic() + 60.0
        while len(probe.roll) < 10 and time.monotonic() < end:
            _feed(probe, out, 0.5, 50.0)
        _feed(probe, out, 2.5, 50.0)            # locks (checked once a second)
        t0, t0_wall = time.monotonic(), time.time()
        _feed(probe, out, 5.5, 50.0, phase=0.005)   # half the pattern later: re-locks
        t1, t1_wall = time.monotonic(), time.time()
        status = probe.wait_for(lambda: probe.last_status('mpc', t1), 3.0)
    finally:
        node.stop()
        probe.close()
    # the one shifted interval is within the timer's tolerance: regular throughout
    checks.check_window(probe, t0, t1)
    # how far off margin a tick may be: 1.5 ms, plus twice the bare timer's typical jitter
    # in the same window (the lock places the tick, the machine's scheduling delays it),
    # at most 3 ms: a tick at a random phase of the 10 ms pattern would be near on 60 %
    floor = np.diff(np.sort(np.asarray(probe.floor_since(t0, t1), dtype=float)))
    slack = min(3e-3, 1.5e-3 + 2.0 * float(np.median(np.abs(floor - checks.DELTA))))
    values = diag_values(status)
    phase = {k: v for k, v in values.items() if k.startswith(('phase', 'trigger'))}
    phase['slack'] = slack
    assert values['phase_lock'] == 'locked' and int(values['phase_shifts']) >= 1, phase
    assert abs(float(values['phase_lag']) - margin) < slack, phase
    import csv
    with open(record, newline='') as handle:
        rows = [r for r in csv.DictReader(handle)
                if t0_wall + 3.0 <= float(r['tick_time']) < t1_wall]
    ticks = np.array([float(r['tick_time']) for r in rows])
    arrivals = np.array([float(r['received_time']) for r in rows])
    # each tick margin after the guidance's typical arrival on the 10 ms pattern (the newest
    # is margin or margin + 10 ms old): judged against the arrivals' median phase, not each
    # tick's own arrival, which this process's feed delays by its own scheduling under load
    # (a late arrival, not a misplaced tick, is what a lag below the margin shows)
    pattern = 0.01
    phases = np.array([math.remainder(a - arrivals[0], pattern) for a in arrivals])
    typical = arrivals[0] + float(np.median(phases))
    off = [math.remainder(t - typical - margin, pattern) for t in ticks]
    near = [abs(x) < slack for x in off]
    # placed: the typical tick within the slack; a tick the starved machine woke late is
    # an outlier of its own (the next one is on the grid again), so half of them near
    evidence = (sorted(round(x * 1e3, 2) for x in off), 'arrival phases [ms]',
                sorted(round(x * 1e3, 2) for x in phases), 'slack', slack)
    assert len(rows) >= 30 and abs(float(np.median(off))) < slack, evidence
    assert sum(near) >= 0.5 * len(rows), evidence


def test_wind_window_speed_model_gives_the_ocp_the_speed_along_the_path(ros, tmp_path):
    """mpc.speed_model wind_window: the node's u = 0 rollout is the core's with the profile."""
    import csv
    from dataclasses import replace
    from kite_mpc import speed_profile
    from kite_mpc.mpc import MpcController
    from kite_mpc.path import make_path
    namespace = f'{NAMESPACE}_speed'
    probe = Probe(namespace, floor_period=checks.DELTA)
    record = tmp_path / 'speed.csv'
    # no dead time, no rate limit: the node's x0 is then the state itself, whatever it sent
    node = RosProcess('mpc', namespace, {'mpc.speed_model': 'wind_window',
                                         'mpc.dead_time': 0.0, 'mpc.rate_limit': False,
                                         'record_file': str(record)}, log_dir=tmp_path)
    path = make_path(params.path_params(_SHIPPED), _SHIPPED['kite.tether_length'])
    out = _Output(d=3.0, eta2=0.1)
    out.s_q = 0.3 * path.length           # where the wind-window factor changes ahead
    try:
        end = time.monotonic() + 60.0
        while len(probe.roll) < 10 and time.monotonic() < end:
            _feed(probe, out, 0.5)
        _feed(probe, out, 1.0)
    finally:
        node.stop()
        probe.close()
    with open(record, newline='') as handle:
        rows = [r for r in csv.DictReader(handle) if r['law'] == 'mpc']
    assert rows, node.output()
    prm = replace(params.mpc_params(_SHIPPED), speed_model='wind_window', dead_time=0.0,
                  rate_limit=False)
    kite = params.kite_params(_SHIPPED)
    with MpcController(prm, kite, _SHIPPED['guidance.lookahead'],
                       _SHIPPED['mpc.sample_period']) as ctrl:
        speeds = speed_profile.interval_speeds(path, out.s_q, out.speed, ctrl.intervals,
                                               ctrl.ocp.step, prm.reel_out_factor)
        assert max(speeds) / min(speeds) > 1.05, speeds      # a profile, not a constant
        mine = ctrl.step(out.d, out.eta2, out.speed, out.lift, 0.05, curvature=0.0,
                         guidance_accel=out.a_s, speed_ahead=speeds)
        ctrl.reset()
        held = ctrl.step(out.d, out.eta2, out.speed, out.lift, 0.05, curvature=0.0,
                         guidance_accel=out.a_s)
    theirs = float(rows[-1]['baseline_objective'])
    assert theirs == pytest.approx(mine.baseline_objective, rel=1e-6)
    assert theirs != pytest.approx(held.baseline_objective, rel=1e-3)
