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
Start-up and shut-down shared by every kite_mpc executable.

* The installed ``share/kite_mpc/config/kite_mpc.yaml`` is always loaded FIRST, as if
  ``--ros-args --params-file <it>`` were the first arguments; files and ``-p`` given on
  the command line come later and so override it. A node started with no arguments
  therefore runs with the shipped defaults, and a user YAML may hold only the values it
  changes. (``KITE_MPC_NO_DEFAULT_PARAMS=1`` switches this off.)
* A parameter that cannot be used at start (missing, wrong type, out of range, a path
  that cannot be flown, ...) is logged with its name and the reason, and the process
  exits with code 2.
* SIGINT (Ctrl-C) and SIGTERM end the executor, the nodes are destroyed, and the
  process exits with code 0.
"""

import os
import signal
import sys
import threading
import traceback

import rclpy
from rclpy.executors import (ExternalShutdownException, ShutdownException,
                             SingleThreadedExecutor)
from rclpy.signals import SignalHandlerOptions

from kite_mpc.nodes.parameters import default_params_file, ParameterError

EXIT_OK = 0
EXIT_BAD_PARAMETER = 2


def with_default_params(argv):
    """Return ``argv`` with the installed default YAML as the first parameter file."""
    argv = list(argv)
    if os.environ.get('KITE_MPC_NO_DEFAULT_PARAMS') == '1':
        return argv
    try:
        path = default_params_file()
    except Exception:  # not installed: the nodes will name the missing parameters
        return argv
    if not os.path.isfile(path):
        return argv
    return argv[:1] + ['--ros-args', '--params-file', path, '--'] + argv[1:]


#: GIL switch interval [s] of every kite_mpc process (Python's default is 5 ms): a timer
#: thread that wakes up gets the interpreter within this time even while another
#: thread computes (the guidance law, the plant), which bounds the tick jitter.
SWITCH_INTERVAL = 1e-4


def make_executor(kind='single_threaded', context=None):
    """
    Return a new executor: SingleThreadedExecutor, or the EventsExecutor for 'events'.

    ``context``: the rclpy context of the nodes it will spin (None: the default one).
    """
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def _spin(executor, stop, logger):
    """Spin one node's executor until ``stop``; a failing callback is logged, not fatal."""
    while not stop.is_set():
        try:
            executor.spin_once(timeout_sec=0.1)
        except (ExternalShutdownException, ShutdownException):
            stop.set()
        except Exception:  # a failing callback is reported, the node goes on
            logger.error('callback failed:\n' + traceback.format_exc(),
                         throttle_duration_sec=5.0)


def run(make_nodes, args=None, name='kite_mpc'):
    """
    Init rclpy, build the nodes with ``make_nodes(stop_event)``, spin them, shut down.

    Each node is spun by its own SingleThreadedExecutor on its own thread, so a node's
    callbacks never wait for another node's (the MPC tick does not wait for the plant
    or the guidance law). rclpy 7.1's MultiThreadedExecutor was measured here to
    re-dispatch queued callbacks in a busy loop (30 % of a core, stalls of 0.6 s for a
    50 ms timer), so it is not used. The first node's ``executor_kind`` ('events': rclpy's
    experimental EventsExecutor, see make_executor) chooses the executors of all.
    ``make_nodes`` returns a list of nodes; it may set
    ``stop_event`` to end the run (``run_duration``). A node may live in a context of
    its own (``rclpy.init(context=..., domain_id=...)``: a second ROS domain, as
    link_emulator's kite side): its executor is made for that context, and every such
    context is shut down after the nodes are destroyed. Before destruction each node's
    ``close()``, if it has one, is called (after the spin threads end). Returns the
    process exit code.
    """
    sys.setswitchinterval(SWITCH_INTERVAL)
    argv = with_default_params(sys.argv if args is None else args)
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    # Ctrl-C and SIGTERM: end the spin loops; the nodes are destroyed in `finally`.
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    logger = rclpy.logging.get_logger(name)
    nodes, executors, threads = [], [], []
    try:
        try:
            nodes = make_nodes(stop)
        except ParameterError as exc:
            logger.fatal(f'cannot start: {exc}')
            return EXIT_BAD_PARAMETER
        kind = getattr(nodes[0], 'executor_kind', 'single_threaded') if nodes else ''
        for node in nodes:
            executor = make_executor(kind, node.context)
            executor.add_node(node)
            executors.append(executor)
            thread = threading.Thread(target=_spin, args=(executor, stop, logger),
                                      name=f'spin_{node.get_name()}', daemon=True)
            threads.append(thread)
            thread.start()
        while not stop.wait(0.2):   # the main thread only waits for the signals
            if not rclpy.ok():
                break
    except KeyboardInterrupt:
        pass
    finally:
        stop.set()
        for thread in threads:
            thread.join(timeout=5.0)
        for node in reversed(nodes):
            close = getattr(node, 'close', None)
            if close is not None:
                close()
        for executor in executors:
            executor.shutdown(timeout_sec=1.0)
        contexts = []
        for node in reversed(nodes):
            if node.context is not rclpy.get_default_context() and \
                    node.context not in contexts:
                contexts.append(node.context)
            node.destroy_node()
        for context in contexts:
            rclpy.try_shutdown(context=context)
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return EXIT_OK
