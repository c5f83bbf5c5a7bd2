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
What the MPC predicted and decided, every tick: ``mpc_prediction`` and ``mpc_decision``.

* ``mpc_prediction`` (nav_msgs/Path, frame ``ground``): the predicted kite positions over
  the horizon of the command that went out (the MPC's, or the guidance law's own rollout
  on a fallback), empty when no prediction exists (stale input) or another source than
  the mode's law commands (manual, envelope). Stamped with the stamp
  of the kite state the tick answered, so rviz, Foxglove and bags line it up with it.
* ``mpc_decision`` (diagnostic_msgs/DiagnosticArray, one status named ``<node>: decision``):
  law, reason, solve and step time, objective and baseline objective, iterations, the
  command and K_GL, the tick's times, the mode, and the output stage: source (mode,
  manual, envelope), what that source requested, the law's roll, whether the rate limit
  changed it, the envelope's state; header stamp = the state's stamp (a bag joins it to
  kite_state and guidance by stamp). Level OK when the MPC's command went out, WARN on a
  fallback or a manual command, ERROR while stale or escaping the envelope.
"""

import math

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Path

from kite_mpc.command_output import REASON_ENVELOPE, SOURCE_MODE
from kite_mpc.nodes import diagnostics as diag
from kite_mpc.nodes import messages as msgs
from kite_mpc.nodes import parameters as params
from kite_mpc.prediction import predicted_positions


class DecisionOutputs:
    """The two per-tick publishers of the mpc node and the path they need."""

    def __init__(self, node, values):
        self._name = f'{node.get_fully_qualified_name()}: decision'
        self._path_pub = node.create_publisher(Path, 'mpc_prediction', msgs.CONTROL_QOS)
        self._decision_pub = node.create_publisher(DiagnosticArray, 'mpc_decision',
                                                   msgs.CONTROL_QOS)
        self.configure(values)

    def configure(self, values):
        """Build the path (path.*, kite.tether_length); raise ParameterError if invalid."""
        from kite_mpc.path import make_path
        radius = values['kite.tether_length']
        try:
            path = make_path(params.path_params(values), radius)
        except params.ParameterError:
            raise
        except (ValueError, OSError) as exc:
            raise params.ParameterError('path', str(exc)) from exc
        self._path, self._radius = path, radius

    @property
    def path(self):
        """Return the SpherePath built from path.* and kite.tether_length."""
        return self._path

    def publish(self, tick, step):
        """Publish the prediction and the decision of ``tick`` (``step`` [s]: the OCP's h)."""
        s, r, o = tick.sample, tick.result, tick.output
        stamp = msgs.ns_to_stamp(s.stamp_ns)
        if r is not None and (o is None or o.source == SOURCE_MODE):   # what flies
            speed = r.speeds if r.speeds is not None else s.speed
            phi, beta = predicted_positions(self._path, s.s_q, r.predicted, speed, step,
                                            s.curvature)
        else:
            phi, beta = (), ()
        self._path_pub.publish(msgs.path_message(phi, beta, self._radius, stamp))

        def num(name):
            return float(getattr(r, name)) if r is not None else math.nan
        values = {'law': tick.law, 'reason': tick.reason or 'none', 'roll_cmd': tick.roll,
                  'K_GL': s.K_GL, 'solve_time': num('solve_time'), 'step_time': num('step_time'),
                  'objective': num('objective'), 'baseline_objective': num('baseline_objective'),
                  'iterations': int(r.iterations) if r is not None else -1,
                  'state_stamp': f'{s.stamp_ns * 1e-9:.9f}', 'tick_time': f'{tick.tick_time:.6f}',
                  'publish_time': f'{tick.publish_time:.6f}', 'input_age': tick.input_age,
                  'prediction_points': len(phi), 'mode': tick.mode}
        if o is not None:   # the output stage (kite_mpc.command_output)
            values.update({'source': o.source, 'requested': o.requested,
                           'law_roll': o.law_roll, 'rate_limited': o.limited,
                           'envelope': o.envelope, 'envelope_violation': o.violation or 'none'})
        level = (diag.OK if tick.law == 'mpc' else
                 diag.ERROR if tick.reason in ('stale', REASON_ENVELOPE) else diag.WARN)
        status = diag.status(self._name, level, tick.law, values)
        self._decision_pub.publish(diag.array(stamp, [status]))
