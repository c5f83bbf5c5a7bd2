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
``guidance``: the guidance law K_GL (core GuidanceLaw) on every kite state.

Subscribes ``kite_state``; for each accepted state publishes ``guidance`` (d, eta, eta2,
L1, a_s, eta_bar, region, K_GL, speed, lift, s_q, curvature) stamped with the state's
stamp. A state for which the core reports no valid output (e.g. speed below
guidance.min_speed) gives no guidance message: the MPC node then sees its input go stale
and applies its stale policy; the reason is counted and logged here.

It owns the path, so it also publishes ``reference_path`` (transient local, again after
every run-time change of path.*) and the kite's recent positions on ``kite_trail``, in
frame ``ground``; both therefore also exist when the kite is external (no plant node).
"""

from collections import Counter, deque
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Path
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import JointState

from kite_mpc.nodes import diagnostics as diag
from kite_mpc.nodes import messages as msgs
from kite_mpc.nodes import parameters as params
from kite_mpc.nodes import runtime


class GuidanceCore:
    """The core objects the guidance node uses, built together from one parameter set."""

    def __init__(self, values):
        from kite_mpc.guidance import GuidanceLaw
        from kite_mpc.path import check_flyable, make_path
        self.radius = values['kite.tether_length']          # [m]
        kite = params.kite_params(values)
        try:
            self.path = make_path(params.path_params(values), self.radius)
            check_flyable(self.path, kite)
            self.law = GuidanceLaw(self.path, kite, params.guidance_params(values), self.radius)
        except params.ParameterError:
            raise
        except (ValueError, TypeError, OSError) as exc:  # incl. UnflyablePathError
            raise params.ParameterError('path', str(exc)) from exc


class GuidanceNode(Node):
    """Compute the guidance law on each kite state and publish its values."""

    def __init__(self, **kwargs):
        super().__init__('guidance', **kwargs)
        self._values = params.declare(self, params.GUIDANCE_NODE)
        self._core = GuidanceCore(self._values)
        self._visual = params.visual_settings(self._values)
        self._input = params.input_settings(self._values)
        self._lock = threading.Lock()
        self._gate = msgs.StampGate()
        self._states = diag.InputHealth(self.get_logger(), 'kite_state')
        self._invalid = Counter()                 # reason -> count of invalid outputs
        self._invalid_log = diag.InputHealth(self.get_logger(), 'guidance',
                                             what='no valid guidance output')
        self._published = 0
        self._resets = 0
        self._compute = diag.Window()             # [s] core compute time per state
        self._last = None                         # newest (sample, output)
        self._recent = deque(maxlen=64)           # (stamp_ns, phi, beta) for recorders
        self._trail = deque(maxlen=self._visual.trail_length)
        self._last_trail_ns = 0

        group = MutuallyExclusiveCallbackGroup()
        self._pub = self.create_publisher(JointState, 'guidance', msgs.CONTROL_QOS)
        self._path_pub = self.create_publisher(Path, 'reference_path', msgs.LATCHED_QOS)
        self._trail_pub = self.create_publisher(Path, 'kite_trail', msgs.TRAIL_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                               msgs.DIAGNOSTICS_QOS)
        self.create_subscription(JointState, 'kite_state', self._on_state,
                                 msgs.EXTERNAL_INPUT_QOS, callback_group=group)
        self.create_timer(self._visual.trail_period, self._on_trail)
        self.create_timer(self._values['diagnostics.period'], self._on_diagnostics)
        self.add_on_set_parameters_callback(params.on_set_callback(self._values, self._apply))
        self._publish_path()
        self.get_logger().info(
            f"guidance law on {self.resolve_topic_name('kite_state')} -> "
            f"{self.resolve_topic_name('guidance')}; path '{self._values['path.shape']}' "
            f'{self._core.path.length:.0f} m long')

    # -- parameters ------------------------------------------------------------------------
    def _apply(self, values, changed):
        if any(n.startswith(('kite.', 'path.', 'guidance.')) and n != 'guidance.reset_gap'
               for n in changed):
            core = GuidanceCore(values)   # raises ParameterError -> the change is refused
            with self._lock:
                self._core = core
            path_changed = any(n.startswith('path.') or n == 'kite.tether_length'
                               for n in changed)
            if path_changed:
                self._publish_path()
        self._input = params.input_settings(values)

    # -- callbacks -------------------------------------------------------------------------
    def _on_state(self, msg):
        now_ns = self.get_clock().now().nanoseconds
        try:
            s = msgs.parse_kite_state(msg)
            previous_ns = self._gate.last_ns
            self._gate.check(s.stamp_ns, now_ns, int(self._input.max_future_stamp * 1e9))
        except msgs.Rejected as exc:
            self._states.reject(exc.code, exc.detail)
            return
        self._states.accepted += 1
        with self._lock:
            core = self._core
        gap = self._values['guidance.reset_gap']
        if previous_ns is not None and (s.stamp_ns - previous_ns) * 1e-9 > gap:
            core.law.reset()   # the kite may be anywhere now: project globally again
            self._resets += 1
        t0 = time.perf_counter()
        out = core.law.compute(s.phi, s.beta, s.phi_dot, s.beta_dot)
        self._compute.add(time.perf_counter() - t0)
        self._recent.append((s.stamp_ns, s.phi, s.beta))
        self._last = (s, out)
        if not out.valid:
            self._invalid[out.reason] += 1
            self._invalid_log.reject(out.reason, 'no guidance message published for this '
                                                 'kite state')
            return
        self._pub.publish(msgs.guidance_message(s.stamp_ns, out))
        self._published += 1

    def state_at(self, stamp_ns):
        """Return (phi, beta) of a recent accepted state with this stamp, or None."""
        for stamp, phi, beta in reversed(self._recent):
            if stamp == stamp_ns:
                return phi, beta
        return None

    def _on_trail(self):
        last = self._last
        if last is None or last[0].stamp_ns == self._last_trail_ns:
            return
        s = last[0]
        self._last_trail_ns = s.stamp_ns
        stamp = msgs.ns_to_stamp(s.stamp_ns)
        self._trail.append(msgs.pose(s.phi, s.beta, self._core.radius, stamp))
        trail = Path()
        trail.header.stamp = stamp
        trail.header.frame_id = msgs.FRAME
        trail.poses = list(self._trail)
        self._trail_pub.publish(trail)

    def _publish_path(self):
        with self._lock:
            core = self._core
        phi, beta = core.path.sample(self._visual.path_points)
        self._path_pub.publish(msgs.path_message(phi, beta, core.radius,
                                                 self.get_clock().now().to_msg()))

    def _on_diagnostics(self):
        values = {'published': self._published, 'tracker_resets': self._resets,
                  'compute_time_mean_window': self._compute.mean,
                  'compute_time_max_window': self._compute.max}
        values.update(self._states.values())
        for reason in sorted(self._invalid):
            values[f'invalid_{reason}'] = self._invalid[reason]
        level, text = diag.OK, 'computing the guidance law'
        last = self._last
        if last is None:
            level, text = diag.WARN, 'no kite_state received yet'
        else:
            s, out = last
            values.update({'d': out.d, 'eta2': out.eta2, 'region': out.region,
                           'K_GL': out.roll,
                           'state_age': (self.get_clock().now().nanoseconds - s.stamp_ns) * 1e-9})
            if not out.valid:
                level, text = diag.WARN, f'no valid guidance: {out.reason}'
        self._compute.reset()
        status = diag.status(f'{self.get_fully_qualified_name()}: guidance', level, text, values)
        self._diag_pub.publish(diag.array(self.get_clock().now().to_msg(), [status]))


def main(args=None):
    """Run the guidance node until Ctrl-C / SIGTERM; return the exit code."""
    return runtime.run(lambda stop: [GuidanceNode()], args=args, name='guidance')


if __name__ == '__main__':
    raise SystemExit(main())
