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
The mpc node's operator layers: ``roll_cmd_manual``, the kite's pose, the output stage.

The core :class:`kite_mpc.command_output.CommandOutput` decides what goes out (envelope >
manual > mpc.mode, every command rate limited to kite.roll_rate_max); this module feeds
it from ROS: a pilot's ``roll_cmd_manual`` (std_msgs/Float64, best effort, stamped by its
arrival on the node's clock), the kite's position and heading from ``kite_state`` (by its
stamp), the parameters ``manual.*``, ``envelope.*`` and the kite's limits (live), and
reports: a log line at each change (manual takes over / ends, the envelope trips /
clears), the values and the level of /diagnostics (ERROR while escaping, WARN while the
pilot commands).
"""

import math

from std_msgs.msg import Float64

from kite_mpc.command_output import (CommandOutput, heading_from_rates, Pose, SOURCE_ENVELOPE,
                                     SOURCE_MANUAL, SOURCE_MODE)
from kite_mpc.nodes import diagnostics as diag
from kite_mpc.nodes import messages as msgs
from kite_mpc.nodes import parameters as params

#: parameters whose change reconfigures the output stage
NAMES = ('kite.psi_max', 'kite.roll_rate_max', 'kite.mass', 'kite.wing_area',
         'kite.lift_coefficient', 'kite.air_density', 'kite.tether_length',
         'mpc.state_timeout')


class Operating:
    """The output stage of one mpc node, its inputs and its reports."""

    def __init__(self, node, values, callback_group=None):
        self._node = node
        self._log = node.get_logger()
        self.stage = CommandOutput(params.output_params(values))
        self.last = None                # the Output of the last tick
        self.mode = values['mpc.mode']  # the mode of the last tick
        self.poses = 0                  # kite_state poses taken
        self.subscription = node.create_subscription(
            Float64, 'roll_cmd_manual', self._on_manual, msgs.EXTERNAL_INPUT_QOS,
            callback_group=callback_group)

    def uses(self, changed):
        """Return True if a change of the parameters ``changed`` concerns the output stage."""
        return any(n.startswith(('manual.', 'envelope.')) or n in NAMES for n in changed)

    def configure(self, values):
        """Take new parameter values (ParameterError if they cannot be used: refused)."""
        self.stage.configure(params.output_params(values))

    def _now(self):
        return self._node.get_clock().now().nanoseconds * 1e-9

    def _on_manual(self, msg):
        why = self.stage.offer_manual(float(msg.data), self._now())
        if why is not None:
            n = self.stage.manual.rejected[why]
            if n == 10 ** round(math.log10(n)):    # the 1st, 10th, 100th, ... of each reason
                self._log.warning(f'roll_cmd_manual {msg.data!r} rejected ({why}; {n} so far): '
                                  'it must be finite and within +-kite.psi_max '
                                  f'{self.stage.params.psi_max:g} rad')

    def observe(self, state):
        """Take a parsed kite_state (KiteStateSample): the pose the envelope judges."""
        self.poses += 1
        self.stage.observe(Pose(state.phi, state.beta,
                                heading_from_rates(state.beta, state.phi_dot, state.beta_dot),
                                state.stamp_ns * 1e-9))

    def decide(self, roll, law, reason, now_ns, d, controller):
        """Return the Output of this tick (``d`` [m] None when the guidance is stale)."""
        out = self.stage.decide(roll, law, reason, now_ns * 1e-9, d)
        last, self.last = self.last, out
        if controller is not None:
            self.mode = controller.mode
            controller.command_sent(out.roll, out.source != SOURCE_MODE)
        was = last.source if last is not None else SOURCE_MODE
        if out.source != was:
            self._report(was, out)
        return out

    def _report(self, was, out):
        env = self.stage.params.envelope
        if out.source == SOURCE_ENVELOPE:
            pose = self.stage.pose
            where = ('no fresh kite_state' if pose is None else
                     f'azimuth {pose.phi:.3f}, elevation {pose.beta:.3f} rad')
            self._log.error(
                f'ENVELOPE: {out.violation} limit crossed ({where}): escaping towards azimuth '
                f'{env.escape_azimuth:g}, elevation {env.escape_elevation:g} rad, then '
                f'loitering, until inside again by the margins')
            return
        if was == SOURCE_ENVELOPE:
            who = 'roll_cmd_manual' if out.source == SOURCE_MANUAL else self.mode
            self._log.warning(f'back inside the envelope: {who} commands again')
        if out.source == SOURCE_MANUAL:
            self._log.warning('manual override: roll_cmd_manual commands (clipped, rate '
                              f'limited); mode {self.mode} keeps running underneath')
        elif was == SOURCE_MANUAL:
            self._log.info(f'manual override ended (no roll_cmd_manual for '
                           f'{self.stage.params.manual.timeout:g} s): {self.mode} commands '
                           'again, rate limited from the last manual command')

    def values(self, now_ns):
        """Return the /diagnostics values of the output stage."""
        st, now = self.stage, now_ns * 1e-9
        age = st.manual.age(now)
        out = {'mode': self.mode,
               'command_source': self.last.source if self.last else 'none',
               'manual_active': st.manual.fresh(now, st.params.manual) is not None,
               'manual_age': age if math.isfinite(age) else math.nan,
               'manual_accepted': st.manual.accepted,
               'manual_commands': st.counts[SOURCE_MANUAL],
               'envelope': ('off' if not st.params.envelope.enabled else
                            'tripped' if st.envelope.tripped else 'inside'),
               'envelope_violation': st.envelope.violation or 'none',
               'envelope_trips': st.envelope.trips,
               'envelope_commands': st.counts[SOURCE_ENVELOPE],
               'kite_states_for_envelope': self.poses,
               'rate_limited_commands': st.limited,
               'roll_rate_max': st.params.roll_rate_max}
        for code, count in sorted(st.manual.rejected.items()):
            out[f'manual_rejected_{code}'] = count
        return out

    def status(self, level, text):
        """Return (level, text) of /diagnostics with the output stage's state put first."""
        st = self.stage
        if st.envelope.tripped:
            return diag.ERROR, (f'ENVELOPE {st.envelope.violation}: escaping (roll_cmd from '
                                f'the escape, not mode {self.mode}); {text}')
        if self.last is not None and self.last.source == SOURCE_MANUAL:
            return max(level, diag.WARN), f'manual override (mode {self.mode} below); {text}'
        return level, text
