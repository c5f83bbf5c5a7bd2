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
L1, a_s, eta_bar, region, K_GL, speed, lift, s_q, curvature, a_bias) stamped with the
state's stamp. Every field is the law at the (estimated) state itself, the MPC's input,
except K_GL with ``guidance.command_delay`` > 0: the law at the state predicted that far
ahead with the newest roll_cmd held (kite_mpc.delay.DelayedGuidance), the command K_GL
sends when it flies; the MPC predicts its own x0 (docs/design.md, "Who predicts over the
delays"). A state for which the core reports no valid output (e.g. speed below
guidance.min_speed) gives no guidance message: the MPC node then sees its input go stale
and applies its stale policy; the reason is counted and logged here.

With ``estimator.enabled`` the state goes through the EKF of :mod:`kite_mpc.estimator`
first (issue 15 item 3): predicted from the previous state's stamp with the roll commands
as they were sent (``roll_cmd``, subscribed best effort like the plant), then fused; the
guidance law, and through the ``guidance`` message the MPC, work on that estimate, so
both laws see the same state. The estimate is published on ``kite_state_estimate``
(with its standard deviations). With ``estimator.bias_noise`` > 0 the filter also
estimates a lateral acceleration bias (issue 23 item 2): it goes out as ``a_bias`` in
the ``guidance`` message (NaN without an estimator or a bias state), for the MPC's
``mpc.disturbance``. A gap longer than guidance.reset_gap or a diverged
update restarts the filter from the measurement (logged, counted); stale, out-of-order
and non-finite states are rejected before (logged, counted). Run-time changes of
estimator.* rebuild the filter, which continues from its estimate.

It owns the path, so it also publishes ``reference_path`` (transient local, again after
every run-time change of path.*) and the kite's recent positions on ``kite_trail``, in
frame ``ground``; both therefore also exist when the kite is external (no plant node).
"""

from collections import Counter, deque
import math
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Path
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from kite_mpc.nodes import diagnostics as diag
from kite_mpc.nodes import messages as msgs
from kite_mpc.nodes import parameters as params
from kite_mpc.nodes import runtime


class GuidanceCore:
    """The core objects the guidance node uses, built together from one parameter set."""

    def __init__(self, values):
        from kite_mpc.delay import DelayedGuidance
        from kite_mpc.path import check_flyable, make_path
        self.radius = values['kite.tether_length']          # [m]
        self.kite = kite = params.kite_params(values)
        try:
            self.path = make_path(params.path_params(values), self.radius)
            check_flyable(self.path, kite)
            # the law at the state; K_GL at the state predicted over guidance.command_delay
            self.law = DelayedGuidance(self.path, kite, params.guidance_params(values),
                                       self.radius)
        except params.ParameterError:
            raise
        except (ValueError, TypeError, OSError) as exc:  # incl. UnflyablePathError
            raise params.ParameterError('path', str(exc)) from exc


def make_estimator(values, previous=None):
    """Return the EstimatorStream of ``values`` (None when estimator.enabled is false)."""
    if not values['estimator.enabled']:
        return None
    from kite_mpc.estimator import EstimatorStream
    try:
        stream = EstimatorStream(params.estimator_params(values), params.kite_params(values),
                                 values['kite.tether_length'], values['guidance.reset_gap'])
    except (ValueError, TypeError) as exc:
        raise params.ParameterError('estimator', str(exc)) from exc
    if previous is not None:
        stream.carry_over(previous)
    return stream


def accel_bias(estimator):
    """
    Return the estimator's lateral acceleration bias [m/s^2] for ``guidance``, or NaN.

    NaN: no estimator, no bias state (``estimator.bias_noise`` 0) or no estimate yet.
    """
    if estimator is None or not estimator.filter.params.bias_noise > 0.0:
        return math.nan
    if estimator.filter.x is None:
        return math.nan
    return estimator.filter.accel_bias


def _measurement(s):
    """Return the core KiteMeasurement of a checked kite_state sample (unmeasured: NaN)."""
    from kite_mpc.plant import KiteMeasurement
    return KiteMeasurement(phi=s.phi, beta=s.beta, phi_dot=s.phi_dot, beta_dot=s.beta_dot,
                           speed=math.nan, heading=math.nan, roll=math.nan,
                           time=s.stamp_ns * 1e-9, at_edge=False)


class GuidanceNode(Node):
    """Compute the guidance law on each kite state and publish its values."""

    def __init__(self, **kwargs):
        super().__init__('guidance', **kwargs)
        self._values = params.declare(self, params.GUIDANCE_NODE)
        self._core = GuidanceCore(self._values)
        self._estimator = make_estimator(self._values)
        self._estimator_std = None                # newest std of (phi, beta, chi, v, psi)
        self._nis = diag.Window()                 # [-] normalised innovation squared
        self._innovation = diag.Window()          # [m] position innovation (2-D)
        self._commands = diag.InputHealth(self.get_logger(), 'roll_cmd')
        self._last_command = 0.0                  # [rad] newest roll_cmd, also when off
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
        self._estimate_pub = self.create_publisher(JointState, 'kite_state_estimate',
                                                   msgs.CONTROL_QOS)
        self.create_subscription(JointState, 'kite_state', self._on_state,
                                 msgs.EXTERNAL_INPUT_QOS, callback_group=group)
        # the commands as sent (best effort, like the plant): the estimator's prediction
        self.create_subscription(Float64, 'roll_cmd', self._on_roll_cmd,
                                 msgs.EXTERNAL_INPUT_QOS, callback_group=group)
        self.create_timer(self._visual.trail_period, self._on_trail)
        self.create_timer(self._values['diagnostics.period'], self._on_diagnostics)
        self.add_on_set_parameters_callback(params.on_set_callback(self._values, self._apply))
        self._publish_path()
        self.get_logger().info(
            f"guidance law on {self.resolve_topic_name('kite_state')} -> "
            f"{self.resolve_topic_name('guidance')}; path '{self._values['path.shape']}' "
            f'{self._core.path.length:.0f} m long; state estimator '
            + ('on (EKF, kite_state_estimate)' if self._estimator is not None else 'off'))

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
        if any(n.startswith(('estimator.', 'kite.')) or n == 'guidance.reset_gap'
               for n in changed):
            with self._lock:
                previous = self._estimator
            estimator = make_estimator(values, previous)   # ParameterError: refused
            if estimator is not None and previous is None and self._commands.accepted:
                estimator.command(self.get_clock().now().nanoseconds * 1e-9,
                                  self._last_command)
            with self._lock:
                self._estimator = estimator
            if (estimator is None) != (previous is None):
                self.get_logger().info('state estimator ' + (
                    'off: guidance uses the raw kite_state' if estimator is None
                    else 'on: guidance uses the EKF estimate'))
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
            core, estimator = self._core, self._estimator
        gap = self._values['guidance.reset_gap']
        if previous_ns is not None and (s.stamp_ns - previous_ns) * 1e-9 > gap:
            core.law.reset()   # the kite may be anywhere now: project globally again
            self._resets += 1
        t0 = time.perf_counter()
        if estimator is not None:
            s = self._estimate(estimator, s, core.radius)
            if s is None:
                return
        # the state's fields as they are (the MPC predicts its x0 itself); K_GL alone is
        # the law at the state predicted over guidance.command_delay (kite_mpc.delay)
        roll, tau = None, 0.0
        if estimator is not None and estimator.filter.x is not None:   # the actual roll
            roll = float(estimator.filter.estimate().roll)
            tau = estimator.filter.params.roll_time_constant
        out = core.law.compute(_measurement(s), self._last_command, roll=roll,
                               roll_time_constant=tau)
        self._compute.add(time.perf_counter() - t0)
        self._recent.append((s.stamp_ns, s.phi, s.beta))
        self._last = (s, out)
        if not out.valid:
            self._invalid[out.reason] += 1
            self._invalid_log.reject(out.reason, 'no guidance message published for this '
                                                 'kite state')
            return
        self._pub.publish(msgs.guidance_message(s.stamp_ns, out, accel_bias(estimator)))
        self._published += 1

    def _on_roll_cmd(self, msg):
        try:
            roll = msgs.parse_roll(msg)
        except msgs.Rejected as exc:
            self._commands.reject(exc.code, exc.detail)
            return
        self._commands.accepted += 1
        self._last_command = roll
        with self._lock:
            estimator = self._estimator
        if estimator is not None:   # in effect from now on (the actuator applies it now)
            estimator.command(self.get_clock().now().nanoseconds * 1e-9, roll)

    def _estimate(self, estimator, s, radius):
        """Return the KiteStateSample of the estimate of the accepted state ``s``, or None."""
        t = s.stamp_ns * 1e-9
        meas = _measurement(s)
        e, event = estimator.step(t, meas)
        log = self.get_logger()
        if event == estimator.GAP:
            log.warning(f'state estimator restarted from the measurement: no kite_state for '
                        f'more than guidance.reset_gap = {estimator.reset_gap:g} s')
        elif event == estimator.DIVERGED:
            log.warning('state estimator restarted from the measurement: the innovation '
                        'was beyond 100 sigma (the kite jumped or the filter diverged)')
        elif event == estimator.OUT_OF_ORDER:
            log.warning('state estimator: a kite_state older than the last one was not used')
            return None
        elif event == estimator.START:
            log.info('state estimator started from the first kite_state')
        f = estimator.filter
        if f.x is None:
            return s
        if math.isfinite(f.nis):
            y = f.innovation
            self._nis.add(f.nis)
            self._innovation.add(math.hypot(y[0] * radius * math.cos(s.beta), y[1] * radius))
        std = f.std()
        self._estimator_std = std
        self._estimate_pub.publish(msgs.full_state_message(s.stamp_ns, e, std))
        return msgs.KiteStateSample(stamp_ns=s.stamp_ns, phi=e.phi, beta=e.beta,
                                    phi_dot=e.phi_dot, beta_dot=e.beta_dot)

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
        estimator, warning = self._estimator_values()
        values.update(estimator)
        level, text = diag.OK, 'computing the guidance law'
        if warning is not None:
            level, text = diag.WARN, warning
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

    def _estimator_values(self):
        """Return the estimator's diagnostic values and a warning text (or None)."""
        with self._lock:
            estimator = self._estimator
        values = {'estimator': 'on' if estimator is not None else 'off',
                  'last_roll_cmd': self._last_command}
        values.update(self._commands.values())
        if estimator is None:
            return values, None
        counts = estimator.counts
        radius = self._core.radius
        values.update({'estimator_updates': counts['update'],
                       'estimator_starts': counts[estimator.START],
                       'estimator_resets_gap': counts[estimator.GAP],
                       'estimator_resets_diverged': counts[estimator.DIVERGED],
                       'estimator_out_of_order': counts[estimator.OUT_OF_ORDER],
                       'estimator_nis_mean_window': self._nis.mean,
                       'estimator_innovation_rms_window': self._innovation.rms})
        std, x = self._estimator_std, estimator.filter.x
        if std is not None and x is not None:
            values.update({
                'estimator_std_east': float(std[0]) * radius * math.cos(float(x[1])),
                'estimator_std_north': float(std[1]) * radius,
                'estimator_std_heading': float(std[2]), 'estimator_std_speed': float(std[3]),
                'estimator_std_roll': float(std[4]), 'estimator_speed': float(x[3]),
                'estimator_roll': float(x[4])})
            if math.isfinite(accel_bias(estimator)):
                values.update({'estimator_accel_bias': accel_bias(estimator),
                               'estimator_std_accel_bias': estimator.filter.bias_std})
        self._nis.reset()
        self._innovation.reset()
        if counts['update'] and not self._commands.accepted:
            return values, 'estimator: no roll_cmd received, its prediction assumes roll 0'
        return values, None


def main(args=None):
    """Run the guidance node until Ctrl-C / SIGTERM; return the exit code."""
    return runtime.run(lambda stop: [GuidanceNode()], args=args, name='guidance')


if __name__ == '__main__':
    raise SystemExit(main())
