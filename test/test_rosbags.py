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

"""The package's bags opened by an independent reader: rosbags (its MCAP and CDR readers)."""

from dataclasses import replace
import os
from pathlib import Path
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from ros_processes import RosProcess
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError
from rosbags.typesys import get_typestore, Stores

from kite_mpc import bag
from kite_mpc import bag_folder
from kite_mpc.evaluation import metrics as mt
from kite_mpc.evaluation.scenarios import default_config_file
from kite_mpc.evaluation.run_bag import trajectory_bag
from kite_mpc.flightlog.simflight import simulate_flight
from kite_mpc.nodes import parameters as params

JAZZY = get_typestore(Stores.ROS2_JAZZY)


def _ours(path):
    """Return {topic: messages} as the package's own reader reads the bag."""
    counts = {}
    for m in bag.read_messages(path):
        counts[m.topic] = counts.get(m.topic, 0) + 1
    return counts


def _open_in_rosbags(path):
    """
    Return {topic: messages} with every message deserialized by rosbags, twice.

    rosbag2.Reader with the Jazzy typestore (our CDR against ROS's definitions), then
    AnyReader with the types parsed from the bag's own schemas (our message definitions).
    """
    counts = {}
    with Reader(Path(path)) as reader:
        for connection, stamp, raw in reader.messages():
            msg = JAZZY.deserialize_cdr(raw, connection.msgtype)
            assert msg is not None and stamp > 0
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
        assert reader.message_count == sum(counts.values())
        types = {c.topic: c.msgtype for c in reader.connections}
    again = {}
    with AnyReader([Path(path)]) as reader:
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            again[connection.topic] = again.get(connection.topic, 0) + 1
    assert again == counts
    assert all(t in bag.TOPICS.values() for t in types.values()), types
    return counts


def _trajectory(n=60):
    t = np.arange(n) * 0.05
    law = np.array(['mpc', 'guidance'] * (n // 2), dtype=object)
    return mt.Trajectory(time=t, phi=0.1 * np.sin(t), beta=np.full(n, 0.45), d=np.cos(t),
                         eta=np.zeros(n), eta2=np.zeros(n), region=np.ones(n),
                         k_gl=0.1 * np.sin(t), roll_cmd=0.1 * np.sin(t), law=law,
                         reason=np.array(['', 'late'] * (n // 2), dtype=object),
                         solve_time=np.full(n, 0.002), objective=np.ones(n),
                         baseline_objective=np.ones(n), speed=np.full(n, 25.0),
                         step_time=np.full(n, 0.003), meta={'scenario': 'x'})


def test_flight_and_evaluation_bags_open_in_rosbags_as_file_and_as_rosbag2_folder(tmp_path):
    values = params.load_layered(default_config_file())
    plant = replace(params.plant_params(values), fidelity='realistic')
    for name in ('sim.mcap', 'sim_folder'):
        simulate_flight(tmp_path / name, values, plant, duration=3.0)
    for name in ('run.mcap', 'run_folder'):      # evaluate --save-runs writes these
        trajectory_bag(_trajectory(), tmp_path / name, command_delay=0.01)
    for name in ('sim', 'run'):
        as_file = _open_in_rosbags(tmp_path / f'{name}.mcap')
        folder = tmp_path / f'{name}_folder'
        assert sorted(os.listdir(folder)) == ['metadata.yaml', f'{name}_folder_0.mcap']
        assert _open_in_rosbags(folder) == as_file == _ours(tmp_path / f'{name}.mcap')
        assert _open_in_rosbags(folder / f'{name}_folder_0.mcap') == as_file   # its file
        assert _ours(folder) == as_file                  # the package reads a folder too
    assert set(_ours(tmp_path / 'run.mcap')) == {'/kite_state', '/kite_state_true',
                                                 '/guidance', '/roll_cmd', '/mpc_decision'}


_WRITER = textwrap.dedent('''
    import sys, time
    from kite_mpc import bag
    w = bag.BagWriter(sys.argv[1])
    w.add_topic('/kite_state', bag.TOPICS['kite_state'])
    w.add_topic('/roll_cmd', bag.TOPICS['roll_cmd'])
    print('ready', flush=True)
    while True:
        now = time.time_ns()
        w.write('/kite_state', bag.joint_state_dict(now, ['azimuth', 'elevation'],
                                                    [0.1, 0.5], [0.0, 0.0]), now)
        w.write('/roll_cmd', {'data': 0.1}, now, now)
        time.sleep(0.005)
''')


@pytest.mark.parametrize('name', ['killed.mcap', 'killed_folder'])
def test_a_killed_recording_is_recovered_for_rosbags_with_every_complete_chunk(tmp_path,
                                                                               name):
    path = tmp_path / name
    proc = subprocess.Popen([sys.executable, '-c', _WRITER, str(path)],
                            stdout=subprocess.PIPE, env=dict(os.environ))
    try:
        assert proc.stdout.readline().strip() == b'ready'
        time.sleep(1.5)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    kept = _ours(path)                  # the package's reader stops at the cut
    assert sum(kept.values()) > 50
    with pytest.raises((ReaderError, FileNotFoundError)):   # no summary / no metadata.yaml
        _open_in_rosbags(path)
    if name.endswith('.mcap'):
        fixed = tmp_path / 'fixed.mcap'
        assert bag_folder.main(['recover', str(path), str(fixed)]) == 0
    else:
        assert bag_folder.main(['recover', str(path)]) == 0
        fixed = path
    assert _open_in_rosbags(fixed) == kept


@pytest.mark.integration
def test_the_controllers_recording_opens_in_rosbags_with_every_message_decoded(tmp_path):
    folder = tmp_path / 'flight'           # bag_file without .mcap: a rosbag2 folder
    run = {'plant.initial_azimuth': -0.3490658503988659, 'status_period': 1.0,
           'plant.initial_elevation': 0.6283185307179586, 'bag_file': str(folder),
           'run_duration': 4.0}
    p = RosProcess('controller', '/it_rosbags', run, log_dir=tmp_path)
    try:
        code = p.wait(60.0)
    finally:
        p.stop(signal.SIGKILL)
    assert code == 0, p.output()[-3000:]
    counts = _open_in_rosbags(folder)
    for topic in ('kite_state', 'kite_state_true', 'guidance', 'roll_cmd', 'mpc_prediction',
                  'mpc_decision', 'reference_path'):
        assert counts.get(f'/it_rosbags/{topic}', 0) > 0, counts
    assert counts.get('/diagnostics', 0) > 0
    assert _open_in_rosbags(folder / 'flight_0.mcap') == counts == _ours(folder)
