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
The state estimator in the nodes (issue 15 item 3), over real DDS.

The closed loop (``controller``) on the realistic plant (gusts, roll lag, 0.3 m position
noise) with ``estimator.enabled``: the estimate the guidance node publishes is judged
against the plant's true state (``kite_state_true``, same stamps): consistent with the
filter's own standard deviations and well inside the measurement noise; the ``guidance``
message (all the MPC sees) is computed from it, so its d is that much closer to the true
d than the raw measurement's (bypass the estimator and that test fails). A guidance node
fed by the test shows gaps, out-of-order and non-finite states logged and counted, the
filter restarted, never a crash.
"""

import math
import threading
import time

import loop_checks as checks
import numpy as np
import pytest
from ros_processes import diag_level, diag_values, Probe, RosProcess, Topology

pytestmark = pytest.mark.integration
NAMESPACE = '/it_estimator'
FEED_NAMESPACE = '/it_estimator_feed'
SETTLE = 3.0     # [s] after the first command: the filter converged, the kite on the path
WINDOW = 10.0    # [s] of states judged
LOOP_PARAMS = {'plant.fidelity': 'realistic', 'plant.seed': 1, 'estimator.enabled': True}


class FullStates:
    """kite_state_true and kite_state_estimate as the probe receives them, by stamp."""

    def __init__(self, probe):
        from sensor_msgs.msg import JointState

        from kite_mpc.nodes import messages as msgs
        self.lock = threading.Lock()
        self.true, self.estimate = {}, {}
        self._subs = [probe.node.create_subscription(JointState, topic, self._keep(store, msgs),
                                                     msgs.CONTROL_QOS)
                      for topic, store in (('kite_state_true', self.true),
                                           ('kite_state_estimate', self.estimate))]

    def _keep(self, store, msgs):
        def callback(msg):
            sample = msgs.parse_full_state(msg)
            with self.lock:
                store[sample.stamp_ns] = sample
        return callback

    def since(self, t0_ns):
        """Return copies of (true, estimate) stamped at or after ``t0_ns``."""
        with self.lock:
            return ({k: v for k, v in self.true.items() if k >= t0_ns},
                    {k: v for k, v in self.estimate.items() if k >= t0_ns})


@pytest.fixture(scope='module')
def loop(ros, tmp_path_factory):
    folder = tmp_path_factory.mktemp('estimator')
    probe = Probe(NAMESPACE)
    full = FullStates(probe)
    topology = Topology('controller', NAMESPACE, LOOP_PARAMS, log_dir=folder)
    topology.probe, topology.full = probe, full
    try:
        checks.wait_for_commands(probe)
        time.sleep(SETTLE)
        with probe.lock:
            t0 = max(s.stamp_ns for _, s in probe.states)
        time.sleep(WINDOW)
        topology.window = (t0, full.since(t0),
                           {s.stamp_ns: s for _, s in list(probe.states) if s.stamp_ns >= t0},
                           {g.stamp_ns: g for _, g in list(probe.guidance)
                            if g.stamp_ns >= t0})
        yield topology
    finally:
        topology.stop()
        probe.close()


def _position_error(a, b, r):
    """Return the 2-D distance [m] of a from b on the sphere of radius r (small)."""
    dphi = (a.phi - b.phi + math.pi) % (2 * math.pi) - math.pi
    return math.hypot(dphi * r * math.cos(b.beta), (a.beta - b.beta) * r)


def _seconds(t0_ns, states):
    """Return the window [s] the ``states`` (by stamp, from ``t0_ns`` on) span."""
    return (max(states) - t0_ns) * 1e-9 if states else 0.0


def _shipped():
    from kite_mpc.nodes import parameters as params
    return params.load_yaml_values(params.default_params_file())


def test_estimate_error_is_consistent_with_the_filter_and_below_the_noise(loop):
    t0, (true, est), raw, _ = loop.window
    r = _shipped()['kite.tether_length']
    stamps = sorted(set(true) & set(est) & set(raw))
    # every state the probe received in the window has its estimate and its true state
    checks.check_samples(len(stamps), len(raw), _seconds(t0, raw), what='estimated states')
    e = np.array([[est[k].phi - true[k].phi, est[k].beta - true[k].beta,
                   est[k].heading - true[k].heading, est[k].speed - true[k].speed,
                   est[k].roll - true[k].roll] for k in stamps])
    e[:, (0, 2)] = (e[:, (0, 2)] + math.pi) % (2 * math.pi) - math.pi
    z = e / np.array([est[k].std for k in stamps])     # normalised by the filter's std
    for i in range(5):       # within 3 sigma as often as a Gaussian would be
        assert np.mean(np.abs(z[:, i]) <= 3.0) >= 0.95, (i, np.sqrt(np.mean(z ** 2, 0)))
    for i in range(4):       # neither over- nor under-confident (the roll is conservative)
        assert 0.2 < math.sqrt(np.mean(z[:, i] ** 2)) < 2.0, (i, np.sqrt(np.mean(z ** 2, 0)))
    est_rms = math.sqrt(np.mean([_position_error(est[k], true[k], r) ** 2 for k in stamps]))
    raw_rms = math.sqrt(np.mean([_position_error(raw[k], true[k], r) ** 2 for k in stamps]))
    assert raw_rms > 0.3, 'the realistic plant lost its measurement noise'
    assert est_rms < 0.15 and est_rms < 0.35 * raw_rms, (est_rms, raw_rms)


def test_guidance_and_so_the_mpc_work_on_the_estimate(loop):
    """The guidance message's d is nearer the true d than the raw measurement's d."""
    from kite_mpc.guidance import GuidanceLaw
    from kite_mpc.nodes import parameters as params
    from kite_mpc.path import make_path
    t0, (true, _), raw, guidance = loop.window
    values = _shipped()
    r = values['kite.tether_length']
    path = make_path(params.path_params(values), r)

    def law():
        return GuidanceLaw(path, params.kite_params(values), params.guidance_params(values), r)
    on_true, on_raw = law(), law()
    errors = {'guidance': [], 'raw': []}
    for k in sorted(set(true) & set(raw) & set(guidance)):
        t, m = true[k], raw[k]
        d_true = on_true.compute(t.phi, t.beta, t.phi_dot, t.beta_dot).d
        d_raw = on_raw.compute(m.phi, m.beta, m.phi_dot, m.beta_dot).d
        errors['guidance'].append(guidance[k].d - d_true)
        errors['raw'].append(d_raw - d_true)
    checks.check_samples(len(errors['raw']), len(raw), _seconds(t0, raw),
                         what='guidance messages')
    rms = {k: math.sqrt(np.mean(np.square(v))) for k, v in errors.items()}
    assert rms['raw'] > 0.2, rms
    assert rms['guidance'] < 0.4 * rms['raw'], rms


def test_diagnostics_report_the_estimator(loop):
    probe = loop.probe
    t = time.monotonic()
    status = probe.wait_for(lambda: probe.last_status('guidance', since=t), 5.0)
    assert status is not None and diag_level(status) == 0, status
    v = diag_values(status)
    assert v['estimator'] == 'on' and int(v['estimator_updates']) > 500
    assert int(v['roll_cmd_accepted']) > 100
    assert int(v['estimator_resets_gap']) == 0 and int(v['estimator_resets_diverged']) == 0
    nis = float(v['estimator_nis_mean_window'])
    assert 1.0 < nis < 12.0, v                    # chi-square with 4 dof: mean 4
    assert 0.0 < float(v['estimator_std_east']) < 0.3, v
    assert 0.0 < float(v['estimator_std_roll']) < 0.26, v


def test_run_time_changes_of_the_estimator_apply(loop):
    probe = loop.probe
    full = loop.full
    (ok, reason), = probe.set_parameters('guidance', {'estimator.position_noise': 0.0})
    assert not ok and 'estimator.position_noise' in reason
    assert probe.set_parameters('guidance', {'estimator.position_noise': 1.0}) == [(True, '')]
    # a larger assumed noise: the filter trusts the measurement less, its std grows
    t = time.monotonic()
    status = probe.wait_for(lambda: probe.last_status('guidance', since=t + 1.2), 5.0)
    assert float(diag_values(status)['estimator_std_east']) > 0.06, diag_values(status)
    assert probe.set_parameters('guidance', {'estimator.enabled': False}) == [(True, '')]
    t = time.monotonic()
    status = probe.wait_for(lambda: probe.last_status('guidance', since=t + 0.1), 5.0)
    assert diag_values(status)['estimator'] == 'off'
    with full.lock:
        n = len(full.estimate)
    time.sleep(0.5)
    with full.lock:
        assert len(full.estimate) == n, 'kite_state_estimate goes on with the estimator off'
    assert probe.set_parameters('guidance', {'estimator.enabled': True,
                                             'estimator.position_noise': 0.3}) == [(True, '')] * 2
    assert probe.wait_for(lambda: len(full.estimate) > n + 20, 5.0)
    assert loop.process('controller').alive()


# --------------------------------------------------- a guidance node fed by the test

def test_gaps_out_of_order_and_non_finite_states_restart_or_skip_never_crash(ros, tmp_path):
    from sensor_msgs.msg import JointState

    from kite_mpc.local_model import KiteParams
    from kite_mpc.nodes import messages as msgs
    from kite_mpc.plant import KitePlant, PlantParams
    probe = Probe(FEED_NAMESPACE)
    node = RosProcess('guidance', FEED_NAMESPACE, {'estimator.enabled': True,
                                                   'diagnostics.period': 0.2},
                      log_dir=tmp_path)
    try:
        pub = probe.node.create_publisher(JointState, 'kite_state', msgs.CONTROL_QOS)
        plant = KitePlant(PlantParams(tether_length=_shipped()['kite.tether_length']),
                          KiteParams())
        clock = probe.node.get_clock()

        def feed(seconds, period=0.02):
            for _ in range(int(seconds / period)):
                m = plant.measure()
                pub.publish(msgs.kite_state_message(clock.now().nanoseconds, m.phi, m.beta,
                                                    m.phi_dot, m.beta_dot))
                plant.advance(0.0, period)
                time.sleep(period)
        assert probe.wait_for(lambda: pub.get_subscription_count() > 0, 20.0), node.output()

        def accepted():              # the node's side of the discovery may come later
            status = probe.last_status('guidance')
            return status is not None and int(diag_values(status).get(
                'kite_state_accepted', 0)) >= 10
        for _ in range(50):
            feed(0.2)
            if accepted():
                break
        assert accepted(), node.output()
        feed(0.5)

        def rejected(code):
            status = probe.last_status('guidance', since=time.monotonic() - 0.25)
            return status is not None and int(diag_values(status).get(
                f'kite_state_rejected_{code}', 0)) >= 1
        for code, offset, phi in (('out_of_order', -500_000_000, 0.0),
                                  ('non_finite', 0, math.nan)):
            for _ in range(10):     # best effort, keep last 1: until one is counted
                m = plant.measure()
                pub.publish(msgs.kite_state_message(clock.now().nanoseconds + offset,
                                                    m.phi + phi, m.beta, m.phi_dot,
                                                    m.beta_dot))
                if probe.wait_for(lambda: rejected(code), 0.5):
                    break
            feed(0.1)
        feed(0.2)
        plant.advance(0.0, 1.0)
        time.sleep(1.0)              # a gap longer than guidance.reset_gap (0.5 s)
        feed(1.0)

        def counted():
            status = probe.last_status('guidance', since=time.monotonic() - 0.3)
            v = diag_values(status) if status is not None else {}
            return status if (int(v.get('estimator_resets_gap', 0)) >= 1
                              and int(v['estimator_updates']) > 40) else None
        status = probe.wait_for(counted, 5.0)
        assert status, node.output()
        v = diag_values(status)
        assert v['estimator_starts'] == '1' and v['estimator_resets_diverged'] == '0', v
        assert int(v['kite_state_rejected_out_of_order']) >= 1, v
        assert int(v['kite_state_rejected_non_finite']) >= 1, v
        assert node.alive(), node.output()
        text = node.output()
        assert 'state estimator restarted from the measurement' in text, text
        assert 'out_of_order' in text and 'non_finite' in text, text
        # no roll_cmd heard: the status says the prediction assumes roll 0
        assert diag_level(status) == 1 and 'no roll_cmd received' in status.message
    finally:
        node.stop()
        probe.close()
