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
Fault table, input rows: bad kite_state and guidance messages, the kite outside the domain.

One ``controller`` process with ``external_kite`` (no plant): the test is the kite. A
feeder thread publishes a VALID kite state every FEED_PERIOD and, FAULT_OFFSET later,
at most one faulty message (kite_state or guidance), so the node under test always has
a valid input and each faulty one is normally taken before the next valid one
overwrites it (the subscriptions keep the newest message only). A stall of the node
longer than the remaining FEED_PERIOD - FAULT_OFFSET does let the next valid message
overwrite a faulty one, legitimately: the kinds of fault not counted are then sent
again, up to SEND_ROUNDS times in all (a kind never counted fails the test). Each test
then checks the invariant of the fault table over its window: roll_cmd once per delta
(count vs elapsed time, loop_checks.check_regular), every |roll_cmd| <= psi_max, the
process alive; and the diagnostic counter that names the fault.
"""

from collections import Counter, deque
from dataclasses import asdict
import math
import queue
import threading
import time
import types

import loop_checks as checks
import pytest
from ros_processes import diag_level, diag_values, Probe, RosProcess

from kite_mpc.nodes import messages as msgs
from kite_mpc.nodes import parameters as params

pytestmark = pytest.mark.integration
NAMESPACE = '/it_faults_inputs'
SHIPPED = params.load_yaml_values(params.default_params_file())
PSI_MAX = SHIPPED['kite.psi_max']           # [rad]
RADIUS = SHIPPED['kite.tether_length']      # [m]
FEED_PERIOD = 0.1    # [s] valid kite states at 10 Hz (fresh: < mpc.state_timeout 0.25 s)
DIAG_PERIOD = 0.25   # [s] diagnostics.period of the process under test
FAULT_OFFSET = 0.02  # [s] a faulty message goes out this long after a valid one
#: share of the faulty messages that may go uncounted: a stall of the node's thread
#: longer than FEED_PERIOD - FAULT_OFFSET lets the next valid message overwrite a faulty
#: one in the depth-1 subscription (seen for up to 5 messages in 43 on the 2-vCPU VM
#: while its host stalled it for up to 160 ms: benchmarks/host_stalls.py).
UNCOUNTED = 0.2
SEND_ROUNDS = 3      # sends of a kind of fault before it must have been counted
#: the valid kite: 5 deg above the crossing of the eight, flying east at 25 m/s.
VALID = dict(phi=0.0, beta=math.radians(31.0), phi_dot=25.0 / (RADIUS * math.cos(0.54)),
             beta_dot=0.0)


class Feeder:
    """Publish the external kite's state every FEED_PERIOD and queued faulty messages."""

    def __init__(self, probe):
        self.probe = probe
        self.clock = probe.node.get_clock()
        self.state_pub = probe.node.create_publisher(msgs.JointState, 'kite_state',
                                                     msgs.CONTROL_QOS)
        self.state = dict(VALID)      # what the valid messages carry
        self.delay = 0.0              # [s] stamp = now - delay
        self.paused = False
        self.last_ns = None           # stamp of the last valid state sent
        self.sent_at = deque(maxlen=1000)   # [s, monotonic] each valid state's publication
        self.faults = queue.SimpleQueue()   # (topic, make(now_ns, last_ns) -> JointState)
        self.sent = 0                 # faulty messages sent
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        next_t = time.monotonic()
        while not self._stop.is_set():
            if not self.paused:
                now = self.clock.now().nanoseconds
                stamp = now - int(self.delay * 1e9)
                s = self.state
                self.state_pub.publish(msgs.kite_state_message(
                    stamp, s['phi'], s['beta'], s['phi_dot'], s['beta_dot']))
                self.last_ns = stamp
                self.sent_at.append(time.monotonic())
            self._sleep_until(next_t + FAULT_OFFSET)
            try:
                topic, make = self.faults.get_nowait()
            except queue.Empty:
                pass
            else:
                msg = make(self.clock.now().nanoseconds, self.last_ns)
                pub = self.state_pub if topic == 'kite_state' else self.probe.guidance_pub
                pub.publish(msg)
                self.sent += 1
            next_t += FEED_PERIOD
            self._sleep_until(next_t)

    def _sleep_until(self, t):
        time.sleep(max(0.0, t - time.monotonic()))

    def send(self, topic, makers):
        """Queue faulty messages and wait until they are all sent."""
        for make in makers:
            self.faults.put((topic, make))
        while not self.faults.empty():
            time.sleep(0.02)
        time.sleep(FEED_PERIOD)

    def close(self):
        """Stop the thread."""
        self._stop.set()
        self._thread.join(timeout=2.0)


@pytest.fixture(scope='module')
def loop(ros, tmp_path_factory):
    probe = Probe(NAMESPACE, floor_period=checks.DELTA)
    # the envelope off: these rows test the input checks and the stale policy alone (from
    # the below-horizon and zenith states the envelope escapes: test_nodes_operating.py)
    process = RosProcess('controller', NAMESPACE,
                         {'external_kite': True, 'diagnostics.period': DIAG_PERIOD,
                          'envelope.enabled': False},
                         log_dir=tmp_path_factory.mktemp('faults_inputs'))
    feeder = Feeder(probe)
    loop = types.SimpleNamespace(probe=probe, process=process, feeder=feeder)
    try:
        probe.arm()   # an external kite: the mpc node commands once configured and activated
        checks.wait_for_commands(probe)
        yield loop
    finally:
        feeder.close()
        process.stop()
        probe.close()


def check_loop_survives(loop, t0, t1=None):
    """Check the fault table's invariant over [t0, t1]: a command per delta, bounded, alive."""
    t1 = time.monotonic() if t1 is None else t1
    rolls = [(t, v) for t, v in loop.probe.rolls_since(t0) if t < t1]
    checks.check_window(loop.probe, t0, t1)
    worst = max(abs(v) for _, v in rolls)
    assert worst <= PSI_MAX, f'|roll_cmd| {worst} > psi_max {PSI_MAX}'
    assert loop.process.alive(), loop.process.output()[-3000:]


def status(loop, node, since):
    """Return (level, values, message) of the newest diagnostics of ``node`` after since."""
    s = loop.probe.wait_for(lambda: loop.probe.last_status(node, since), 5.0)
    assert s is not None, f'no /diagnostics from {node}'
    return diag_level(s), diag_values(s), s.message


def counters(loop, node, prefix):
    """Return {key: int} of the counters of ``node`` whose key starts with ``prefix``."""
    _, values, _ = status(loop, node, time.monotonic())
    return {k: int(v) for k, v in values.items() if k.startswith(prefix)}


def wait_until_fresh(loop):
    """Wait until the mpc node is no longer stale (after a test that made it so)."""
    ok = loop.probe.wait_for(
        lambda: (lambda s: s is not None and diag_level(s) < 2)(
            loop.probe.last_status('mpc', time.monotonic() - DIAG_PERIOD)), 10.0)
    assert ok, 'the mpc node did not recover from stale guidance'


def send_until_counted(loop, topic, faults, node, prefix):
    """
    Send ``faults`` [(reason code, make)] on ``topic``; check the counters of ``node``.

    Every kind of fault must be counted under its reason code, and nearly all of the
    messages sent: kinds not counted yet are sent again (see the module doc).
    """
    before = counters(loop, node, prefix)
    sent, pending = Counter(), list(faults)
    for _ in range(SEND_ROUNDS):
        loop.feeder.send(topic, [make for _, make in pending])
        sent.update(code for code, _ in pending)
        time.sleep(2 * DIAG_PERIOD)
        after = counters(loop, node, prefix)
        got = {code: after.get(prefix + code, 0) - before.get(prefix + code, 0)
               for code in sent}
        missing = {code for code, n in got.items() if n == 0}
        if not missing:
            break
        pending = [(code, make) for code, make in faults if code in missing]
    report = {code: (got[code], sent[code]) for code in sorted(sent)}
    ok = (all(1 <= n <= sent[code] for code, n in got.items())
          and sum(got.values()) >= (1.0 - UNCOUNTED) * sum(sent.values()))
    assert ok, f'(counted, sent) per reason: {report}'


def _state(stamp_ns, **change):
    m = msgs.kite_state_message(stamp_ns, VALID['phi'], VALID['beta'], VALID['phi_dot'],
                                VALID['beta_dot'])
    for k, v in change.items():
        setattr(m, k, v)
    return m


def _with(values, index, bad):
    values = list(values)
    values[index] = bad
    return values


BAD_NUMBERS = (math.nan, math.inf, -math.inf)


def kite_state_faults():
    """Return [(reason code, make(now_ns, last_ns))] of every malformed kite_state."""
    p, v = [VALID['phi'], VALID['beta']], [VALID['phi_dot'], VALID['beta_dot']]
    out = []
    for i in range(2):
        for bad in BAD_NUMBERS:
            out.append(('non_finite', lambda now, last, i=i, bad=bad:
                        _state(now, position=_with(p, i, bad))))
            out.append(('non_finite', lambda now, last, i=i, bad=bad:
                        _state(now, velocity=_with(v, i, bad))))
    out += [
        ('wrong_length', lambda now, last: _state(now, position=p[:1])),
        ('wrong_length', lambda now, last: _state(now, velocity=v + [0.0])),
        ('misnamed', lambda now, last: _state(now, name=['azimuth', 'height'])),
        ('misnamed', lambda now, last: _state(now, name=['azimuth', 'azimuth'])),
        ('duplicate', lambda now, last: _state(last)),
        ('out_of_order', lambda now, last: _state(last - 20_000_000)),
        ('future_stamp', lambda now, last: _state(now + 60_000_000_000)),
    ]
    return out


def test_malformed_kite_states_are_rejected_and_counted_while_roll_cmd_goes_on(loop):
    t0 = time.monotonic()
    send_until_counted(loop, 'kite_state', kite_state_faults(), 'guidance',
                       'kite_state_rejected_')
    check_loop_survives(loop, t0)


def _guidance(now_ns, sample, **values):
    """Return a guidance message of ``sample`` stamped now, with some values replaced."""
    fields = dict(asdict(sample), roll=sample.K_GL)
    out = types.SimpleNamespace(**fields)
    m = msgs.guidance_message(now_ns, out)
    for name, value in values.items():
        m.position[msgs.GUIDANCE_NAMES.index(name)] = value
    return m


def test_malformed_guidance_is_rejected_by_the_mpc_node_while_roll_cmd_goes_on(loop):
    sample = loop.probe.wait_for(lambda: loop.probe.guidance and loop.probe.guidance[-1][1],
                                 5.0)
    assert sample, 'no guidance from the controller'
    faults = [('non_finite', lambda now, last, n=n, bad=bad: _guidance(now, sample, **{n: bad}))
              for n in msgs.GUIDANCE_NAMES for bad in BAD_NUMBERS]

    def short(now, last):
        m = _guidance(now, sample)
        m.position = list(m.position[:-1])
        return m

    def misnamed(now, last):
        m = _guidance(now, sample)
        m.name = ['cross_track'] + list(m.name[1:])
        return m

    def future(now, last):
        return _guidance(now + 60_000_000_000, sample)
    faults += [('wrong_length', short), ('misnamed', misnamed), ('future_stamp', future),
               ('out_of_range', lambda now, last: _guidance(now, sample, K_GL=2 * PSI_MAX)),
               ('out_of_range', lambda now, last: _guidance(now, sample, K_GL=-1.5)),
               ('bad_value', lambda now, last: _guidance(now, sample, region=4.0)),
               ('bad_value', lambda now, last: _guidance(now, sample, speed=0.0))]
    t0 = time.monotonic()
    send_until_counted(loop, 'guidance', faults, 'mpc', 'guidance_rejected_')
    check_loop_survives(loop, t0)
    assert '(out_of_range)' in loop.process.output()


def _outside_domain_goes_stale_then_recovers(loop, guidance_reason, **state):
    """Feed ``state`` for 2 s: no guidance (reason counted), stale policy, bounded commands."""
    key = f'invalid_{guidance_reason}'
    before = counters(loop, 'guidance', 'invalid_').get(key, 0)
    t0 = time.monotonic()
    loop.feeder.state = dict(VALID, **state)
    try:
        time.sleep(2.0)
        level, values, message = status(loop, 'mpc', time.monotonic())
        g_level, g_values, g_message = status(loop, 'guidance', time.monotonic())
    finally:
        loop.feeder.state = dict(VALID)
    assert level == 2 and 'stale' in message, message
    assert int(values['loiter_commands']) > 0
    assert int(g_values.get(key, 0)) - before >= 0.8 * 2.0 / FEED_PERIOD
    assert g_level == 1 and guidance_reason in g_message, g_message
    wait_until_fresh(loop)
    check_loop_survives(loop, t0)   # before, during and after


def test_kite_below_the_horizon_gives_no_guidance_and_the_stale_policy_flies_on(loop):
    _outside_domain_goes_stale_then_recovers(loop, 'outside_domain', beta=-0.02)


def test_kite_past_the_zenith_gives_no_guidance_and_the_stale_policy_flies_on(loop):
    _outside_domain_goes_stale_then_recovers(loop, 'outside_domain', beta=math.pi / 2 + 0.02)


def test_kite_at_rest_gives_no_guidance_and_the_stale_policy_flies_on(loop):
    _outside_domain_goes_stale_then_recovers(loop, 'speed_too_low', phi_dot=0.0, beta_dot=0.0)


@pytest.mark.parametrize('name, state', [
    ('barely_flying', dict(phi_dot=1.5 / (RADIUS * math.cos(VALID['beta'])))),  # 1.5 m/s
    ('far_from_the_path_flying_away', dict(phi=1.2, beta=0.3,
                                           phi_dot=25.0 / (RADIUS * math.cos(0.3)))),
    ('near_the_zenith', dict(beta=math.radians(88.0),
                             phi_dot=25.0 / (RADIUS * math.cos(math.radians(88.0))))),
])
def test_valid_but_extreme_kite_states_get_a_bounded_command_every_tick(loop, name, state):
    t0 = time.monotonic()
    loop.feeder.state = dict(VALID, **state)
    try:
        time.sleep(checks.RATE_WINDOW)   # the window the count tolerance is stated for
        t1 = time.monotonic()
        # a snapshot of the node: stale if the newest state is older than mpc.state_timeout
        # at that instant, which a stall of this process's 10 Hz feeder (or of the nodes)
        # of 0.15 s makes true; the node is right then. Guidance that does not flow for
        # an extreme state is stale in every snapshot: up to three are looked at
        for _ in range(3):
            level, values, message = status(loop, 'mpc', time.monotonic())
            if level < 2:
                break
    finally:
        loop.feeder.state = dict(VALID)
    check_loop_survives(loop, t0, t1)
    # a guidance message for (all but a few of) the states the feeder sent in the window
    sent = [t for t in loop.feeder.sent_at if t0 <= t < t1]
    guidance = [g for t, g in loop.probe.guidance_since(t0) if t < t1 + 0.2]
    checks.check_samples(len(guidance), len(sent), t1 - t0, 1.0 / FEED_PERIOD,
                         f'guidance messages for the {name} states')
    assert level < 2, message                 # guidance flows: not stale
    assert values['last_law'] in ('mpc', 'guidance'), values


def test_delayed_kite_states_are_stale_and_the_stale_policy_flies_on(loop):
    """Stamps in order but 1 s old (a lagging sensor): the MPC does not act on them."""
    t0 = time.monotonic()
    loop.feeder.delay = 1.0
    try:
        time.sleep(2.0)
        level, values, message = status(loop, 'mpc', time.monotonic())
    finally:
        loop.feeder.delay = 0.0
    assert level == 2 and 'stale' in message, message
    assert float(values['input_age']) > SHIPPED['mpc.state_timeout']
    wait_until_fresh(loop)
    check_loop_survives(loop, t0)


def test_kite_state_drop_out_holds_then_loiters_and_recovers(loop):
    """The state source stops for 1.5 s (plant, sensor or link down) and comes back."""
    before = counters(loop, 'guidance', 'tracker_resets').get('tracker_resets', 0)
    t0 = time.monotonic()
    loop.feeder.paused = True
    try:
        time.sleep(1.5)
        level, values, message = status(loop, 'mpc', time.monotonic())
    finally:
        loop.feeder.paused = False
    assert level == 2 and 'stale' in message, message
    wait_until_fresh(loop)
    check_loop_survives(loop, t0)
    loiter = SHIPPED['mpc.stale_roll']
    late = [v for t, v in loop.probe.rolls_since(t0 + 1.0) if t < t0 + 1.4]
    assert late and all(abs(v) == loiter for v in late)
    after = counters(loop, 'guidance', 'tracker_resets')['tracker_resets']
    assert after == before + 1   # the gap > guidance.reset_gap: projected globally again
