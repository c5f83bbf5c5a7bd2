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
The loop over link_emulator on real DDS: a kite domain and a ground domain, one flight.

Kite domain: plant and steering_buffer; ground domain (the session's): controller with
external_kite (armed) on the shipped defaults: no link option set, the link measured;
link_emulator with 20 % Gilbert-Elliott loss in bursts of 4 both ways, 20-80 ms delay,
2 % duplicates and 2 s outages every 5 s from 4 s, the only path.
"""

import importlib.util
import math
from pathlib import Path
import signal
import time

from kite_mpc.link import DirectionParams, OutageSchedule
from kite_mpc.nodes import parameters as params
import pytest
from ros_processes import claim_domain_id, diag_values, Probe, RosProcess, stop_all
from test_link import loss_rate_sigma, SIGMAS

pytestmark = pytest.mark.integration
FLIGHT = 12.5          # [s] after the emulator starts: two outages, the second one over
OUTAGE = 2.0           # [s]
PERIOD = 5.0           # [s]
START = 4.0            # [s] (the loop armed and the first plans played)
LOSS = DirectionParams(loss=0.2, loss_model='gilbert_elliott', burst_length=4.0, delay=0.02,
                       jitter=0.06, duplicate=0.02)   # each way
VALUES = params.load_yaml_values(params.default_params_file())
RATE = VALUES['steering.rate']   # [Hz]


def _benchmark():
    spec = importlib.util.spec_from_file_location(
        'link_benchmark', Path(__file__).resolve().parents[1] / 'benchmarks' / 'link.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope='module')
def flight(ros, tmp_path_factory):
    bench = _benchmark()
    log = tmp_path_factory.mktemp('link')
    kite_domain, lock = claim_domain_id()
    kite_env = {'ROS_DOMAIN_ID': str(kite_domain)}
    link = {'link.kite_domain': kite_domain, 'link.seed': 3, 'link.outage_duration': OUTAGE,
            'link.outage_period': PERIOD, 'link.outage_start': START,
            'link.downlink_topics': 'roll_cmd::roll_cmd_ground,roll_plan',
            'diagnostics.period': 0.5}
    for side in ('uplink', 'downlink'):
        link.update({f'link.{side}.{k}': getattr(LOSS, k) for k in (
            'loss', 'loss_model', 'burst_length', 'delay', 'jitter', 'duplicate')})
    kite = bench.KiteSide(kite_domain)
    probe = Probe('/', name='link_test')
    procs = []
    try:
        procs.append(RosProcess('plant', env=kite_env, log_dir=log))
        procs.append(RosProcess('steering_buffer', env=kite_env, log_dir=log,
                                params={'diagnostics.period': 0.5}))
        procs.append(RosProcess('controller', log_dir=log, params={'external_kite': True}))
        probe.arm('mpc')
        procs.append(RosProcess('link_emulator', params=link, log_dir=log))
        t_start = time.time()
        time.sleep(FLIGHT)
        alive = [p.name for p in procs if p.alive()]
        link_status = probe.last_status('link_emulator')
        mpc_status = probe.last_status('mpc')
        states = [t + (time.time() - time.monotonic()) for t, _ in probe.states]
    finally:
        codes = stop_all(procs, signal.SIGINT)
        logs = {p.name: p.output() for p in procs}
        probe.close()
        kite.close()
        lock.close()
    yield dict(bench=bench, kite=kite, alive=alive, codes=codes, logs=logs, start=t_start,
               link=diag_values(link_status) if link_status else {},
               mpc=diag_values(mpc_status) if mpc_status else {}, states=states)


def test_no_process_crashed_and_the_log_is_rate_limited(flight):
    assert len(flight['alive']) == 4 and flight['codes'] == [0, 0, 0, 0], flight['logs']
    text = '\n'.join(flight['logs'].values())
    assert 'Traceback' not in text
    # per process, cause and second
    assert max(map(flight['bench']._warning_bursts, flight['logs'].values())) <= 1
    assert min(flight['kite'].beta) > 0.0                      # no ground hit


def test_the_actuator_gets_a_command_every_tick_through_loss_and_outages(flight):
    t = [r[0] for r in flight['kite'].roll]
    assert t and t[-1] > flight['start'] + FLIGHT - 1.0
    gaps = [b - a for a, b in zip(t, t[1:])]
    # the buffer sits next to the plant: its 40 Hz never waits for the link
    assert max(gaps) < 0.25 and len(t) > 0.8 * RATE * (t[-1] - t[0])


def test_the_buffer_goes_safe_within_its_bound_in_each_outage_and_plays_plans_again(flight):
    s = flight['kite'].steering
    assert s is not None
    assert int(s['safe_entered']) == 2                         # both 2 s outages
    assert float(s['safe_delay_max']) <= float(s['safe_after']) + 2.0 / RATE
    assert s['mode'] == 'plan'                                 # the link is back
    # every return from hold / safe is counted by what took over first; each one a plan led
    # is spliced onto the roll that flew (issue 40). Where the ground's plain command came
    # back first (the link loses either), the buffer slews to it and the first plan after
    # it is spliced onto that: splices may then exceed the plan-led returns
    plan_led, command_led = int(s['returns_plan']), int(s['returns_command'])
    assert plan_led + command_led >= 2, s                      # both outages at least
    assert int(s['splices']) >= plan_led, s
    assert int(s['splices']) == 0 or 0.0 < float(s['splice_max']) <= 2 * VALUES['kite.psi_max']
    resumes = flight['bench']._resumes(flight['kite'], flight['states'], OUTAGE)
    assert len(resumes) == 2 and max(resumes) < 1.0, resumes   # fresh plans within 1 s


def test_the_link_counts_what_it_did_and_the_ground_went_stale_and_resumed(flight):
    # every bound below comes from the configured loss and outage schedule (the test's
    # own constants, not the emulator's report of them): no outages, no random loss, or
    # a loss rate other than asked for fails one of them
    v = flight['link']
    assert int(v['uplink_reordered']) > 0 and int(v['downlink_duplicated']) > 0
    assert int(v['uplink_overflow']) == 0 and int(v['uplink_in_flight']) < 20
    elapsed = float(v['elapsed'])                   # [s] of the link at its last status
    windows = [w for w in OutageSchedule(OUTAGE, PERIOD, START).windows(elapsed)]
    out_time = sum(min(b, elapsed) - a for a, b in windows)
    assert len(windows) == 2 and out_time > 1.5 * OUTAGE, (elapsed, windows)
    # the outages: kite_state (plant.publish_rate) is lost for as long as the link is out
    rate = VALUES['plant.publish_rate']
    lost_out = int(v['uplink_lost_outage'])
    assert abs(lost_out - rate * out_time) <= 0.1 * rate * out_time + 2 * len(windows), \
        (lost_out, rate * out_time)
    assert int(v['downlink_lost_outage']) > 0
    # the random loss: of the packets offered outside the outages, both ways, 20 % within
    # a few standard errors of the bursty chain (bursts of 4 packets)
    lost = sum(int(v[f'{side}_lost_random']) for side in ('uplink', 'downlink'))
    offered = sum(int(v[f'{side}_offered']) - int(v[f'{side}_lost_outage'])
                  for side in ('uplink', 'downlink'))
    tol = SIGMAS * loss_rate_sigma(LOSS, offered)
    assert abs(lost / offered - LOSS.loss) < tol, (lost, offered, tol)
    # the ground: stale through each outage, less its state timeout and the link's delay
    log = flight['logs']['controller']
    assert 'guidance stale' in log and 'MPC resumes' in log
    m = flight['mpc']
    delta = VALUES['mpc.sample_period']             # [s] one tick
    blind = sum(max(0.0, (min(b, elapsed) - a) - VALUES['mpc.state_timeout']
                    - LOSS.delay - LOSS.jitter) for a, b in windows)
    stale = int(m.get('fallback_stale', 0))          # the ticks the ground was stale
    assert stale >= math.floor(blind / delta) - 2, (stale, blind / delta)
    published = int(m['published'])
    share = float(m['mpc_share'])
    assert 0.3 < share <= 1.0 - (math.floor(blind / delta) - 2) / published, (share, published)


def test_the_ground_measures_the_links_delays_on_its_shipped_defaults(flight):
    # issue 40: no link parameter set; the mpc node finds the link from the states' ages
    # and the kite side's acks of the plans, within what the test's link does each way
    m = flight['mpc']
    assert VALUES['mpc.link_delay'] < 0.0 and VALUES['mpc.compensate_age']   # shipped
    assert m['link_linked'] == 'True' and m['link_clock_fault'] == 'False', m
    delta = VALUES['mpc.sample_period']
    up, down = float(m['link_uplink_age']), float(m['link_downlink'])
    # the state's age: the uplink's delay, plus the guidance node and at most one tick
    assert LOSS.delay <= up <= LOSS.delay + LOSS.jitter + delta, up
    # the plan's: the downlink's delay, plus the relay's and the buffer's few ms
    assert LOSS.delay <= down <= LOSS.delay + LOSS.jitter + 0.01, down
    assert float(m['link_downlink_planned']) == pytest.approx(down, abs=LOSS.jitter)
    assert int(m['link_acks']) > 20 and int(m['link_round_trips']) == 0
