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

"""MCAP bags as rosbag2 writes them: schemas, layout, the recorder, a kill mid-flight."""

import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import textwrap
import time

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.reader import read_ros2_messages
import numpy as np
import pytest
from ros_processes import RosProcess
import yaml

from kite_mpc import bag
from kite_mpc.evaluation import run_report
from kite_mpc.flightlog import report as flight_report
from kite_mpc.flightlog.log import read_flight
from kite_mpc.nodes import parameters as node_params

SEPARATOR = '=' * 80


def _dependencies_in_order(text):
    return [line[len('MSG: '):] for line in text.split('\n') if line.startswith('MSG: ')]


def test_schema_is_the_full_ros2msg_text_in_rosbag2s_order():
    text = bag.message_definition('nav_msgs/msg/Path')
    path_msg = Path(bag._interface_file('nav_msgs/msg/Path', '.msg')).read_text()
    assert text.startswith(path_msg)              # the type itself first, no delimiter
    # depth first, each type once, sorted per file (rosbag2's std::set)
    assert _dependencies_in_order(text) == [
        'geometry_msgs/PoseStamped', 'geometry_msgs/Pose', 'geometry_msgs/Point',
        'geometry_msgs/Quaternion', 'std_msgs/Header', 'builtin_interfaces/Time']
    header = Path(bag._interface_file('std_msgs/msg/Header', '.msg')).read_text()
    assert f'\n{SEPARATOR}\nMSG: std_msgs/Header\n{header}' in text
    assert text.count(SEPARATOR) == 6
    joint = bag.message_definition('sensor_msgs/msg/JointState')
    assert _dependencies_in_order(joint) == ['std_msgs/Header', 'builtin_interfaces/Time']
    diag = bag.message_definition('diagnostic_msgs/msg/DiagnosticArray')
    assert _dependencies_in_order(diag) == ['diagnostic_msgs/DiagnosticStatus',
                                            'diagnostic_msgs/KeyValue', 'std_msgs/Header',
                                            'builtin_interfaces/Time']
    assert SEPARATOR not in bag.message_definition('std_msgs/msg/Float64')
    assert bag.type_hash('sensor_msgs/msg/JointState').startswith('RIHS01_')


def _write_small_bag(path, flush_period=bag.FLUSH_PERIOD):
    w = bag.BagWriter(path, flush_period=flush_period)
    w.add_topic('/kite_state', bag.TOPICS['kite_state'])
    w.add_topic('/roll_cmd', bag.TOPICS['roll_cmd'])
    w.add_topic('/mpc_decision', bag.TOPICS['mpc_decision'])
    w.add_topic('/mpc_prediction', bag.TOPICS['mpc_prediction'])
    for k in range(50):
        stamp = 1_000_000_000 + k * 25_000_000
        w.write('/kite_state', bag.joint_state_dict(stamp, ('azimuth', 'elevation'),
                                                    (0.01 * k, 0.4), (0.1, 0.0)), stamp + 300)
        w.write('/roll_cmd', {'data': 0.001 * k}, stamp + 5_000_000)
        w.write('/mpc_decision', bag.diagnostic_dict(stamp, 'mpc: decision', 0, 'mpc',
                                                     {'law': 'mpc', 'roll_cmd': 0.001 * k}),
                stamp + 6_000_000)
        pose = {'header': {'stamp': bag.stamp_dict(stamp), 'frame_id': 'ground'},
                'pose': {'position': {'x': 1.0, 'y': 2.0, 'z': 3.0},
                         'orientation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}}}
        w.write('/mpc_prediction', {'header': pose['header'], 'poses': [pose, pose]},
                stamp + 6_000_000)
    w.close()


def test_bag_has_rosbag2s_layout_and_reads_back_with_the_mcap_ros2_decoder(tmp_path):
    path = tmp_path / 'small.mcap'
    _write_small_bag(path)
    with open(path, 'rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary.statistics.message_count == 200
        assert {s.name: s.encoding for s in summary.schemas.values()} == {
            'sensor_msgs/msg/JointState': 'ros2msg', 'std_msgs/msg/Float64': 'ros2msg',
            'diagnostic_msgs/msg/DiagnosticArray': 'ros2msg', 'nav_msgs/msg/Path': 'ros2msg'}
        for channel in summary.channels.values():
            assert channel.message_encoding == 'cdr'
            qos = yaml.safe_load(channel.metadata['offered_qos_profiles'])
            assert qos[0]['reliability'] == 'reliable' and qos[0]['history'] == 'keep_last'
            assert qos[0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
            assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
        assert summary.chunk_indexes                      # chunked and indexed
        messages = list(reader.iter_decoded_messages())
    assert len(messages) == 200
    first = next(m for m in messages if m[1].topic == '/kite_state')
    schema, channel, message, decoded = first
    assert list(decoded.name) == ['azimuth', 'elevation']
    assert message.log_time == 1_000_000_300 and message.publish_time == 1_000_000_000
    roll = [m for m in messages if m[1].topic == '/roll_cmd'][3]
    assert roll[3].data == pytest.approx(0.003)
    assert roll[2].publish_time == roll[2].log_time       # no header: the receive time
    path_msg = next(m for m in messages if m[1].topic == '/mpc_prediction')[3]
    assert path_msg.poses[1].pose.position.z == 3.0
    # mcap-ros2-support's own reader too
    topics = {m.channel.topic for m in read_ros2_messages(str(path))}
    assert topics == {'/kite_state', '/roll_cmd', '/mpc_decision', '/mpc_prediction'}


def test_a_zstd_compressed_bag_as_ros2_bag_record_can_write_it_reads_the_same(tmp_path):
    # ros2 bag record --storage-preset-profile zstd_fast: compressed chunks
    from mcap.writer import CompressionType, Writer
    plain = tmp_path / 'plain.mcap'
    _write_small_bag(plain)
    packed = tmp_path / 'zstd.mcap'
    with open(plain, 'rb') as source, open(packed, 'wb') as handle:
        reader = make_reader(source)
        summary = reader.get_summary()
        w = Writer(handle, compression=CompressionType.ZSTD, chunk_size=4096)
        w.start(profile='ros2', library='test')
        schemas = {s.id: w.register_schema(s.name, s.encoding, s.data)
                   for s in summary.schemas.values()}
        channels = {c.id: w.register_channel(c.topic, c.message_encoding,
                                             schemas[c.schema_id], c.metadata)
                    for c in summary.channels.values()}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            w.add_message(channels[channel.id], message.log_time, message.data,
                          message.publish_time)
        w.finish()
    a = [(m.topic, m.log_time, repr(m.message)) for m in bag.read_messages(plain)]
    b = [(m.topic, m.log_time, repr(m.message)) for m in bag.read_messages(packed)]
    assert len(a) == 200 and a == b


def test_a_truncated_bag_yields_its_complete_chunks_and_says_so(tmp_path):
    path = tmp_path / 'small.mcap'
    _write_small_bag(path, flush_period=0.0)     # a chunk per message
    data = path.read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:len(data) // 2])
    result = bag.ReadResult()
    n = len(list(bag.read_messages(cut, result=result)))
    assert result.truncated and 0 < n < 200
    full = bag.ReadResult()
    assert len(list(bag.read_messages(path, result=full))) == 200 and not full.truncated
    not_mcap = tmp_path / 'text.mcap'
    not_mcap.write_text('hello')
    with pytest.raises(bag.BagError, match='not an MCAP file'):
        list(bag.read_messages(not_mcap))


_WRITER = textwrap.dedent('''
    import sys, time
    from kite_mpc import bag
    w = bag.BagWriter(sys.argv[1])
    w.add_topic('/kite_state', bag.TOPICS['kite_state'])
    print('ready', flush=True)
    while True:
        now = time.time_ns()
        w.write('/kite_state', bag.joint_state_dict(now, ('azimuth', 'elevation'),
                                                    (0.1, 0.4), (0.0, 0.0)), now)
        time.sleep(0.01)
''')


def _wait_for_readable(path, wanted, count, timeout=60.0):
    """Wait until more than ``count`` messages of the bag being written are ``wanted``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            if sum(map(wanted, bag.read_messages(path, result=bag.ReadResult()))) > count:
                return
        except bag.BagError:       # not there yet, or not even its magic written
            pass
        time.sleep(0.1)
    raise AssertionError(f'{path}: not {count} readable messages within {timeout} s')


def test_sigkill_of_a_writer_leaves_a_bag_missing_at_most_the_last_second(tmp_path):
    path = tmp_path / 'killed.mcap'
    proc = subprocess.Popen([sys.executable, '-c', _WRITER, str(path)], stdout=subprocess.PIPE,
                            env=dict(os.environ))
    try:
        assert proc.stdout.readline().strip() == b'ready'
        _wait_for_readable(path, lambda m: True, 100)   # not a fixed wait: as the writer goes
        killed_ns = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    result = bag.ReadResult()
    messages = list(bag.read_messages(path, result=result))
    assert result.truncated
    assert len(messages) > 100
    assert (killed_ns - messages[-1].log_time) * 1e-9 < 1.0


# --------------------------------------------------------------------------- over DDS

NAMESPACE = '/it_bag'
RUN_PARAMS = {'plant.initial_azimuth': -0.3490658503988659,
              'plant.initial_elevation': 0.6283185307179586, 'status_period': 1.0}


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    """One short controller run with record_file and bag_file (SIGINT at the end)."""
    folder = tmp_path_factory.mktemp('bag_run')
    params = dict(RUN_PARAMS, record_file=str(folder / 'run.csv'),
                  bag_file=str(folder / 'run.mcap'), run_duration=9.0)
    p = RosProcess('controller', NAMESPACE, params, log_dir=folder)
    try:
        code = p.wait(60.0)
    finally:
        p.stop(signal.SIGKILL)
    assert code == 0, p.output()[-3000:]
    return folder


@pytest.mark.integration
def test_controller_bag_reads_back_with_the_mcap_ros2_reader(recorded):
    counts = {}
    for m in read_ros2_messages(str(recorded / 'run.mcap')):
        counts[m.channel.topic] = counts.get(m.channel.topic, 0) + 1
    for topic in ('kite_state', 'kite_state_true', 'guidance', 'roll_cmd', 'mpc_prediction',
                  'mpc_decision', 'reference_path'):
        assert counts.get(f'{NAMESPACE}/{topic}', 0) > 0, counts
    assert counts['/diagnostics'] > 0
    ticks = counts[f'{NAMESPACE}/mpc_decision']
    assert counts[f'{NAMESPACE}/roll_cmd'] == pytest.approx(ticks, abs=2)
    # kite_state at plant.publish_rate against one tick per mpc.sample_period (40 vs 20 Hz)
    shipped = node_params.load_yaml_values(node_params.default_params_file())
    per_tick = shipped['plant.publish_rate'] * shipped['mpc.sample_period']
    assert counts[f'{NAMESPACE}/kite_state'] >= 0.75 * per_tick * ticks
    with open(recorded / 'run.mcap', 'rb') as handle:
        meta = {m.name: m.metadata for m in make_reader(handle).iter_metadata()}
    assert meta['kite_mpc_parameters']['bag_file'].endswith("run.mcap'")


@pytest.mark.integration
def test_report_of_the_bag_equals_the_report_of_the_csv_of_the_same_run(recorded, tmp_path):
    from_bag = read_flight(recorded / 'run.mcap')
    from_csv = read_flight(recorded / 'run.csv')
    n = min(len(from_bag.ticks), len(from_csv.ticks))
    assert n > 100 and abs(len(from_bag.ticks) - len(from_csv.ticks)) <= 2
    for name in ('time', 'd', 'eta2', 'phi', 'beta', 'speed'):
        np.testing.assert_allclose(getattr(from_bag.ticks, name)[:n],
                                   getattr(from_csv.ticks, name)[:n], atol=2e-6)
    np.testing.assert_allclose(from_bag.ticks.roll_cmd[:n], from_csv.ticks.roll_cmd[:n],
                               rtol=2e-6, atol=1e-9)
    assert list(from_bag.ticks.law[:n]) == list(from_csv.ticks.law[:n])
    a = run_report.summarize(_head(from_bag.ticks, n), latency=from_bag.latency[:n])
    b = run_report.summarize(_head(from_csv.ticks, n), latency=from_csv.latency[:n])
    for key in ('ticks', 'mpc_share', 'fallbacks'):
        assert a[key] == b[key]
    for key in ('duration_s', 'capture_time_s', 'rms_d_after_capture_m', 'steady_rms_d_m',
                'roll_rate_rms_rad_s', 'steady_roll_rate_rms_rad_s', 'solve_time_median_s',
                'solve_time_p99_s'):
        assert a[key] == pytest.approx(b[key], rel=1e-4, abs=1e-6, nan_ok=True), key
    assert math.isfinite(a['capture_time_s'])
    # the bag's latency is the recorder's receive time of roll_cmd: a little later
    assert 0.0 <= a['latency_median_s'] - b['latency_median_s'] < 0.003
    assert flight_report.main([str(recorded / 'run.mcap'), '--out', str(tmp_path)]) == 0
    assert (tmp_path / 'run.png').read_bytes()[:4] == b'\x89PNG'


#: [rad] how far two answers of the same OCP, each converged to mpc.tolerance from another
#: warm start, may lie apart (0.0073 rad seen on a loaded machine): 1 deg
CHAIN_TOLERANCE = math.radians(1.0)


def _replay_decisions(path):
    """Return the replay's decisions in tick order: (law, recorded law, |difference|)."""
    out = []
    for m in bag.read_messages(path, ('/replay/mpc_decision',)):
        v = {kv.key: kv.value for kv in m.message.status[0].values}
        out.append((v['law'], v['recorded_law'], abs(float(v['difference']))))
    return out


def _replay_verdict(decisions):
    """
    Return '' if the replay reproduced the live commands, else why not.

    Up to the first tick where the live law differs (a late tick: no solve, or one
    harvested later), live and replay share one warm-start chain: the same commands to
    mpc_decision's 6 digits. After it the chains differ and each answer is the solver's
    to its tolerance: within CHAIN_TOLERANCE. Ticks of different laws are too few.
    """
    same = [(i, diff) for i, (law, rec, diff) in enumerate(decisions) if law == rec]
    first = next((i for i, (law, rec, _) in enumerate(decisions) if law != rec),
                 len(decisions))
    chained = [diff for i, diff in same if i < first]
    apart = [diff for i, diff in same if i >= first]
    if len(same) < 0.9 * len(decisions):      # a live 'late' fallback is the MPC offline
        return f'{len(same)} of {len(decisions)} ticks of the same law'
    if chained and max(chained) >= 2e-6:
        return f'one chain ({first} ticks), yet {max(chained):.3g} rad apart'
    if apart and max(apart) >= CHAIN_TOLERANCE:
        return f'after tick {first}: {max(apart):.3g} rad apart'
    return ''


@pytest.mark.integration
def test_replay_of_the_controller_bag_with_its_settings_gives_the_live_commands(
        recorded, tmp_path):
    from kite_mpc.flightlog import replay as rp
    from kite_mpc.flightlog.identify import load_values
    flight = read_flight(recorded / 'run.mcap')
    values = load_values('', flight)       # the recorded parameters
    summary = rp.replay(str(recorded / 'run.mcap'), values, str(tmp_path / 'replay.mcap'))
    assert summary['ticks'] == summary['recorded_ticks'] > 100
    assert summary['k_gl_max_difference'] == 0.0          # the same law on the same states
    assert _replay_verdict(_replay_decisions(tmp_path / 'replay.mcap')) == ''
    # a replay that ignored a recorded setting of the MPC alone (the same K_GL, no new NLP)
    other = dict(values, **{'mpc.dead_time': 2.0 * values['mpc.dead_time']})
    rp.replay(str(recorded / 'run.mcap'), other, str(tmp_path / 'other.mcap'))
    assert _replay_verdict(_replay_decisions(tmp_path / 'other.mcap')) != ''
    assert rp.main([str(recorded / 'run.csv')]) == 2   # a CSV has no kite_state to replay


def test_tools_refuse_bad_input_with_exit_code_2(tmp_path, capsys):
    from kite_mpc.flightlog import replay as rp
    text = tmp_path / 'x.mcap'
    text.write_text('not a bag')
    assert rp.main([str(text)]) == 2
    assert 'not an MCAP bag' in capsys.readouterr().err
    path = tmp_path / 'small.mcap'
    _write_small_bag(path)
    assert rp.main([str(path), '--budget', '0']) == 2
    assert '--budget' in capsys.readouterr().err


@pytest.mark.integration
def test_recorder_without_a_bag_file_exits_with_code_2_naming_it():
    from ros_processes import run_to_exit
    code, output = run_to_exit('recorder', {}, timeout=30.0, namespace='/it_bag_empty')
    assert code == 2 and 'bag_file' in output


def _head(tr, n):
    from dataclasses import fields, replace
    cut = {f.name: getattr(tr, f.name)[:n] for f in fields(tr)
           if f.name != 'meta' and getattr(tr, f.name) is not None}
    return replace(tr, **cut)


@pytest.mark.integration
def test_sigkill_of_the_controller_leaves_a_readable_bag(tmp_path):
    params = dict(RUN_PARAMS, bag_file=str(tmp_path / 'killed.mcap'))
    p = RosProcess('controller', NAMESPACE + '_kill', params, log_dir=tmp_path)
    try:
        deadline = time.monotonic() + 40.0
        while 'active: commanding' not in p.output() and time.monotonic() < deadline:
            time.sleep(0.2)
        _wait_for_readable(tmp_path / 'killed.mcap',
                           lambda m: m.topic.endswith('/mpc_decision'), 40)
        killed_ns = time.time_ns()
        p.proc.send_signal(signal.SIGKILL)
        p.proc.wait(timeout=10)
    finally:
        p.stop(signal.SIGKILL)
    result = bag.ReadResult()
    messages = list(bag.read_messages(tmp_path / 'killed.mcap', result=result))
    assert result.truncated, 'a killed recorder cannot have written the summary'
    decisions = [m for m in messages if m.topic.endswith('/mpc_decision')]
    assert len(decisions) > 40, p.output()[-2000:]
    assert (killed_ns - max(m.log_time for m in messages)) * 1e-9 < 1.0
    assert flight_report.report(tmp_path / 'killed.mcap', tmp_path)[0]['ticks'] == \
        len(decisions)


@pytest.mark.integration
def test_excite_flies_k_gl_plus_roll_steps_and_the_recorder_records_it(tmp_path):
    namespace = NAMESPACE + '_excite'
    amplitude = math.radians(4.0)
    common = {'plant.initial_elevation': 0.4537856055185257}
    processes = [
        RosProcess('recorder', namespace, {'bag_file': str(tmp_path / 'excite.mcap')},
                   log_dir=tmp_path),
        RosProcess('plant', namespace, common, log_dir=tmp_path),
        RosProcess('guidance', namespace, common, log_dir=tmp_path),
        RosProcess('excite', namespace, {'excitation.amplitude': amplitude,
                                         'excitation.duration': 60.0,
                                         'excitation.max_distance': 1000.0},
                   log_dir=tmp_path)]
    try:
        deadline = time.monotonic() + 60.0
        while 'excitation:' not in processes[3].output() and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(8.0)
    finally:
        codes = [p.stop(signal.SIGINT, timeout=15.0) for p in reversed(processes)]
    assert codes[-1] == 0, processes[0].output()[-2000:]     # the recorder closed its bag
    messages = list(bag.read_messages(tmp_path / 'excite.mcap', ('roll_cmd', 'guidance')))
    guidance = [(m.log_time, dict(zip(m.message.name, m.message.position))['K_GL'])
                for m in messages if m.topic.endswith('/guidance')]
    rolls = [(m.log_time, m.message.data) for m in messages if m.topic.endswith('/roll_cmd')]
    assert len(rolls) > 60, processes[3].output()[-2000:]
    times = [t for t, _ in guidance]
    psi_max = math.radians(15.0)
    offsets, on_levels = [], []
    for t, roll in rolls:
        # the excite node took the newest guidance it had: one of the last few recorded
        k = int(np.searchsorted(times, t))
        candidates = [roll - g for _, g in guidance[max(0, k - 3):k]] or [math.nan]
        level = [c for c in candidates
                 if np.isclose(abs(c), amplitude, atol=1e-9) or abs(c) < 1e-12]
        on_levels.append(bool(level) or math.isclose(abs(roll), psi_max, abs_tol=1e-9))
        offsets.append(level[0] if level else candidates[-1])
    offsets = np.array(offsets)
    assert np.mean(on_levels) > 0.9          # K_GL + a level (or clipped at psi_max)
    assert np.any(offsets > 0.5 * amplitude) and np.any(offsets < -0.5 * amplitude)
