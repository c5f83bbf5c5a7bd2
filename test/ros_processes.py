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
Start the INSTALLED kite_mpc executables as processes and talk to them over DDS.

Used by the integration tests and by benchmarks/loop_timing.py. Children inherit the
environment (ROS_DOMAIN_ID, LD_LIBRARY_PATH the ROS wheels need, ROS_LOG_DIR), write
their output to a log file, and are always ended (SIGINT, then SIGKILL) by ``stop``.
"""

from collections import defaultdict, deque
import fcntl
import math
import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time

from ament_index_python.packages import get_package_prefix


#: command put before every executable (e.g. ['chrt', '-f', '20'] for real-time priority).
PREFIX = []
#: every child started and not yet stopped (the conftest ends them at session end).
LIVE = set()


def claim_domain_id():
    """
    Lock and return (a free ROS domain id in 1..232, the open lock file).

    The lock is held while the returned file stays open, so concurrent test runs and
    benchmarks on one machine never share a domain (0 is left to interactive use).
    """
    folder = Path(tempfile.gettempdir()) / 'kite_mpc_ros_domains'
    folder.mkdir(exist_ok=True)
    ids = list(range(1, 233))
    random.SystemRandom().shuffle(ids)
    for domain_id in ids:
        handle = open(folder / f'{domain_id}.lock', 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        return domain_id, handle
    raise RuntimeError('no free ROS_DOMAIN_ID in 1..232')


def kill_leftovers():
    """SIGKILL every child still running (last line of defence against orphans)."""
    for p in list(LIVE):
        p.stop(signal.SIGKILL, timeout=5.0)


def executable(name: str) -> str:
    """Return <prefix>/lib/kite_mpc/<name>, where ``ros2 run kite_mpc <name>`` looks."""
    return os.path.join(get_package_prefix('kite_mpc'), 'lib', 'kite_mpc', name)


class RosProcess:
    """One installed executable running as a child process."""

    def __init__(self, name, namespace='', params=None, ros_args=(), log_dir=None, env=None,
                 command=None):
        self.name = name
        if command is None:
            args = list(PREFIX) + [executable(name), '--ros-args']
            if namespace:
                args += ['-r', f'__ns:={namespace}']
            for key, value in (params or {}).items():
                args += ['-p', f'{key}:={_ros_value(value)}']
            args += list(ros_args)
        else:
            args = list(command)
        self.args = args
        log_dir = Path(log_dir or tempfile.mkdtemp(prefix='kite_mpc_proc_'))
        self.log_path = log_dir / f"{namespace.strip('/').replace('/', '_') or 'root'}_{name}.log"
        self._log = open(self.log_path, 'wb')
        self.proc = subprocess.Popen(args, stdout=self._log, stderr=subprocess.STDOUT,
                                     env=dict(os.environ, **(env or {})),
                                     start_new_session=True)
        LIVE.add(self)

    def alive(self) -> bool:
        """Return True while the process runs."""
        return self.proc.poll() is None

    def wait(self, timeout: float) -> int:
        """Wait for the exit and return its code (raises subprocess.TimeoutExpired)."""
        return self.proc.wait(timeout=timeout)

    def stop(self, sig=signal.SIGINT, timeout=10.0):
        """End the process (``sig``, then SIGKILL after ``timeout``) and return its exit code."""
        if self.proc.poll() is None:
            try:
                self.proc.send_signal(sig)
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)
        self._log.close()
        LIVE.discard(self)
        return self.proc.returncode

    def output(self) -> str:
        """Return what the process printed so far."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')


def _ros_value(value) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return value if value else "''"
    return repr(value)


def run_to_exit(name, params=None, timeout=30.0, namespace=''):
    """Run an executable to its end; return (exit code, output)."""
    p = RosProcess(name, namespace=namespace, params=params)
    try:
        code = p.wait(timeout)
    finally:
        p.stop(signal.SIGKILL)
    return code, p.output()


def floor_timer(namespace, period, log_dir=None):
    """Start the bare-timer floor (test/floor_timer.py) publishing ``floor_tick``."""
    script = Path(__file__).with_name('floor_timer.py')
    return RosProcess('floor_timer', namespace, log_dir=log_dir,
                      command=[sys.executable, str(script), namespace or '/', repr(period)])


class Probe:
    """
    An rclpy node in the test process that records what the kite_mpc nodes publish.

    With ``floor_period`` [s] it also starts the bare-timer floor (:func:`floor_timer`)
    in the same namespace and records its ``floor_tick`` like roll_cmd: the machine's own
    regularity in the same window, for the timing checks (test/loop_checks.py).
    """

    def __init__(self, namespace, name='probe', floor_period=None):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64

        from kite_mpc.nodes import messages as msgs
        self._msgs = msgs
        self.namespace = namespace
        self.node = rclpy.create_node(name, namespace=namespace)
        self.lock = threading.Lock()
        self.roll = deque(maxlen=20000)      # (receive time [s, monotonic], value [rad])
        #: roll_cmd receive times are the middleware's (MessageInfo received_timestamp,
        #: taken by the DDS thread as the sample arrives), not the Python callback's:
        #: this process's own scheduling (GIL, executor) is not the node's jitter
        self.roll_sent = deque(maxlen=20000)  # publication time of each roll_cmd [s, monotonic]
        #: publication times are the writer's (MessageInfo source_timestamp): what the timing
        #: checks judge. A stall of this process delays the DDS thread too and the backlog
        #: arrives as a burst (measured: stopped 1 s, 69 receptions in a 3 s window of 60
        #: publications, the floor's alike), so reception times judge this process
        self._wall_to_monotonic = time.monotonic() - time.time()
        self.guidance = deque(maxlen=20000)  # (receive time, GuidanceSample)
        self.states = deque(maxlen=20000)    # (receive time, KiteStateSample)
        self.floor = deque(maxlen=20000)     # publication time of floor_tick (bare timer)
        #: the mpc node's own account of each tick that published (mpc_decision):
        #: (tick time, publication time) [s, monotonic] from its tick_time and publish_time
        #: (ROS time, the system clock here: no test that judges timing uses sim time)
        self.decisions = deque(maxlen=20000)
        self.diagnostics = defaultdict(lambda: deque(maxlen=200))  # name -> (t, status)
        qos = msgs.CONTROL_QOS
        self.node.create_subscription(Float64, 'roll_cmd', self._on_roll, qos)
        self.node.create_subscription(Float64, 'floor_tick', self._on_floor, qos)
        self.node.create_subscription(JointState, 'guidance', self._on_guidance, qos)
        self.node.create_subscription(JointState, 'kite_state', self._on_state, qos)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag,
                                      msgs.DIAGNOSTICS_QOS)
        self.node.create_subscription(DiagnosticArray, 'mpc_decision', self._on_decision, qos)
        self.guidance_pub = self.node.create_publisher(JointState, 'guidance', qos)
        self._executor = SingleThreadedExecutor()
        self._executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        self.floor_process = (floor_timer(namespace, floor_period)
                              if floor_period is not None else None)

    def _spin(self):
        from rclpy._rclpy_pybind11 import InvalidHandle
        while not self._stop.is_set():
            try:
                self._executor.spin_once(timeout_sec=0.05)
            except InvalidHandle:
                # a test destroyed a publisher, subscription or client of the probe while
                # the wait set held it: the next spin_once builds the wait set without it
                continue

    def _stamp(self, info, key, latest):
        """
        Return the middleware's stamp ``key`` of a sample [s, monotonic], at most ``latest``.

        ``key``: 'received_timestamp' or 'source_timestamp' of MessageInfo (wall clock, ns);
        ``latest`` where the middleware gives none.
        """
        ns = info.get(key, 0) if isinstance(info, dict) else 0
        return min(ns * 1e-9 + self._wall_to_monotonic, latest) if ns > 0 else latest

    def _times(self, info):
        """Return (reception, publication) time of a sample [s, monotonic]."""
        received = self._stamp(info, 'received_timestamp', time.monotonic())
        return received, self._stamp(info, 'source_timestamp', received)

    def _on_roll(self, msg, info):
        received, sent = self._times(info)
        with self.lock:
            self.roll.append((received, msg.data))
            self.roll_sent.append(sent)

    def _on_floor(self, msg, info):
        _, sent = self._times(info)
        with self.lock:
            self.floor.append(sent)

    def _on_guidance(self, msg):
        try:
            sample = self._msgs.parse_guidance(msg)
        except self._msgs.Rejected:
            return
        with self.lock:
            self.guidance.append((time.monotonic(), sample))

    def _on_state(self, msg):
        try:
            sample = self._msgs.parse_kite_state(msg)
        except self._msgs.Rejected:
            return
        with self.lock:
            self.states.append((time.monotonic(), sample))

    def _on_diag(self, msg):
        now = time.monotonic()
        with self.lock:
            for status in msg.status:
                self.diagnostics[status.name].append((now, status))

    def _on_decision(self, msg):
        for status in msg.status:
            values = diag_values(status)
            try:
                tick = float(values['tick_time']) + self._wall_to_monotonic
                sent = float(values['publish_time']) + self._wall_to_monotonic
            except (KeyError, ValueError):
                continue
            with self.lock:
                self.decisions.append((tick, sent))

    def ticks_since(self, t0, t1=math.inf):
        """Return [(tick, publication)] [s, monotonic] of the mpc node's ticks in [t0, t1)."""
        with self.lock:
            return sorted((t, p) for t, p in self.decisions if t0 <= t < t1)

    def rolls_since(self, t0):
        """Return [(t, roll)] received after monotonic time ``t0``."""
        with self.lock:
            return [(t, v) for t, v in self.roll if t >= t0]

    def sent_since(self, t0, t1=math.inf):
        """Return the publication times of the roll_cmd received, sent in [t0, t1)."""
        with self.lock:
            return sorted(t for t in self.roll_sent if t0 <= t < t1)

    def floor_since(self, t0, t1=math.inf):
        """Return the floor_tick publication times in [t0, t1) (the bare-timer floor)."""
        with self.lock:
            return [t for t in self.floor if t0 <= t < t1]

    def guidance_since(self, t0):
        """Return [(t, GuidanceSample)] received after ``t0``."""
        with self.lock:
            return [(t, g) for t, g in self.guidance if t >= t0]

    def last_status(self, node, since=0.0):
        """Return the newest DiagnosticStatus of ``<namespace>/<node>`` received after since."""
        prefix = f"{self.namespace.rstrip('/')}/{node}: "
        with self.lock:
            found = [(t, s) for name, q in self.diagnostics.items() if name.startswith(prefix)
                     for t, s in q if t >= since]
        return max(found, key=lambda ts: ts[0])[1] if found else None

    def wait_for(self, predicate, timeout, period=0.05):
        """Poll ``predicate()`` until it returns a truthy value or ``timeout`` passes."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            value = predicate()
            if value:
                return value
            time.sleep(period)
        return predicate()

    def _service(self, node, service):
        """Return the full name of ``service`` of ``<namespace>/<node>``."""
        return f"{self.namespace.rstrip('/')}/{node}/{service}"

    def set_parameters(self, node, values, timeout=20.0, atomically=False):
        """Set parameters of ``<namespace>/<node>``; return [(successful, reason)]."""
        from rcl_interfaces.srv import SetParameters, SetParametersAtomically
        from rclpy.parameter import Parameter
        srv, name = ((SetParametersAtomically, 'set_parameters_atomically') if atomically
                     else (SetParameters, 'set_parameters'))
        request = srv.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
        answer = self._call(srv, self._service(node, name), request, timeout)
        results = [answer.result] if atomically else answer.results
        return [(r.successful, r.reason) for r in results]

    def get_parameters(self, node, names, timeout=20.0):
        """Return {name: value} of parameters of ``<namespace>/<node>``."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python
        answer = self._call(GetParameters, self._service(node, 'get_parameters'),
                            GetParameters.Request(names=list(names)), timeout)
        return {n: parameter_value_to_python(v) for n, v in zip(names, answer.values)}

    def describe_parameters(self, node, names, timeout=20.0):
        """Return the ParameterDescriptors of ``names`` served by ``<namespace>/<node>``."""
        from rcl_interfaces.srv import DescribeParameters
        answer = self._call(DescribeParameters, self._service(node, 'describe_parameters'),
                            DescribeParameters.Request(names=list(names)), timeout)
        return {d.name: d for d in answer.descriptors}

    def stop_floor(self):
        """Stop the floor timer (what it sent so far stays recorded)."""
        if self.floor_process is not None:
            self.floor_process.stop()

    def _call(self, srv, name, request, timeout):
        """Call the service ``name`` of type ``srv``; return its response (raises on timeout)."""
        client = self.node.create_client(srv, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise TimeoutError(f'no service {name}')
            future = client.call_async(request)
            end = time.monotonic() + timeout
            while not future.done() and time.monotonic() < end:
                time.sleep(0.01)
            if not future.done():
                raise TimeoutError(f'{name} did not answer')
            return future.result()
        finally:
            self.node.destroy_client(client)

    def change_state(self, node, transition, timeout=30.0):
        """Trigger the lifecycle ``transition`` ('configure', 'activate', ...) of ``node``."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState
        request = ChangeState.Request()
        request.transition.id = getattr(Transition, f'TRANSITION_{transition.upper()}')
        return self._call(ChangeState, self._service(node, 'change_state'), request,
                          timeout).success

    def lifecycle_state(self, node, timeout=10.0):
        """Return the label of the lifecycle state of ``node`` ('active', 'inactive', ...)."""
        from lifecycle_msgs.srv import GetState
        return self._call(GetState, self._service(node, 'get_state'), GetState.Request(),
                          timeout).current_state.label

    def arm(self, node='mpc'):
        """Configure and activate a lifecycle node (what a real kite's operator does)."""
        assert self.change_state(node, 'configure'), f'{node}: configure failed'
        assert self.change_state(node, 'activate'), f'{node}: activate failed'

    def close(self):
        """Stop spinning and destroy the node (and the floor timer)."""
        self.stop_floor()
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


def diag_values(status):
    """Return a DiagnosticStatus's key/value pairs as a dict."""
    return {kv.key: kv.value for kv in status.values}


def diag_level(status) -> int:
    """Return the level of a DiagnosticStatus as an int (0 OK, 1 WARN, 2 ERROR)."""
    level = status.level
    return level[0] if isinstance(level, (bytes, bytearray)) else int(level)


def stop_all(processes, sig=signal.SIGINT):
    """Stop every process in ``processes`` (never raises) and return their exit codes."""
    codes = []
    for p in processes:
        try:
            codes.append(p.stop(sig))
        except Exception:  # keep ending the others
            try:
                p.proc.kill()
            except Exception:
                pass
            codes.append(None)
    return codes


class Topology:
    """The closed loop as ``controller`` (one process) or plant + guidance + mpc (three)."""

    def __init__(self, kind, namespace, params=None, log_dir=None):
        self.kind = kind
        self.namespace = namespace
        self.processes = []
        names = ['controller'] if kind == 'controller' else ['plant', 'guidance', 'mpc']
        try:
            for name in names:
                self.processes.append(RosProcess(name, namespace, params, log_dir=log_dir))
        except Exception:
            stop_all(self.processes)
            raise

    def process(self, name):
        """Return the RosProcess called ``name``."""
        return next(p for p in self.processes if p.name == name)

    def replace(self, name, params=None):
        """Stop ``name`` if it still runs (SIGKILL, as a crash) and start a new one instead."""
        old = self.process(name)
        old.stop(signal.SIGKILL)
        new = RosProcess(name, self.namespace, params, log_dir=old.log_path.parent)
        self.processes[self.processes.index(old)] = new
        return new

    def outputs(self):
        """Return the output of every process (for failure messages)."""
        return '\n'.join(f'--- {p.name} ---\n{p.output()[-3000:]}' for p in self.processes)

    def stop(self, sig=signal.SIGINT):
        """Stop every process; return their exit codes."""
        return stop_all(self.processes, sig)
