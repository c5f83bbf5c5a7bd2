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
The mpc node's side of the lap-indexed residual learner (issue 31, docs/learning.md).

The learning itself is the step's (``MpcController.step`` with ``on_path``: the learner
is fed each new state, in every mode, K_GL's ticks too, and the learned speeds and
residual are in the step's prediction model, so ``mpc_prediction`` shows the learned
prediction).  :class:`NodeLearning` gives the step where the state is (:meth:`on_path`),
logs what the step could not use, loads the profile of ``learning.file`` into each
controller built and saves it every ``learning.save_period`` and at close, offers the
service ``~/reset_learning`` (std_srvs/Trigger: drops what was learned, also in a
controller being built) and the learning state for ``/diagnostics``.  Bad input never
raises out of here (a rate-limited log line).
"""

import math
import os
import time

from std_srvs.srv import Trigger

from kite_mpc.mpc_inputs import OnPath
from kite_mpc.residual import PROFILE_ERRORS


class NodeLearning:
    """The learner's parameters, file, reset service and diagnostics in the mpc node."""

    def __init__(self, node, values, running=None):
        self._node = node
        self._file = str(values.get('learning.file', '') or '')
        self._period = float(values.get('learning.save_period', 0.0))
        self._saved_at = time.monotonic()
        self._controller = None          # the last controller built (attach)
        self._running = running or (lambda: None)   # the controller that flies now
        node.create_service(Trigger, '~/reset_learning', self._on_reset)

    def attach(self, controller):
        """Load the saved profile into ``controller``'s learner (a new or rebuilt one)."""
        self._controller = controller
        learner = getattr(controller, 'learner', None)
        if learner is None or not self._file:
            return
        if not os.path.exists(self._file):
            self._node.get_logger().info(f'learning.file {self._file}: none yet, learning '
                                         'from scratch (saved there)')
            return
        try:
            controller.load_learned(self._file)
        except PROFILE_ERRORS as exc:
            self._node.get_logger().warning(f'learning.file {self._file} not loaded ({exc}): '
                                            'learning from scratch')
            return
        state = learner.summary()
        self._node.get_logger().info(
            f"learned profile loaded from {self._file}: coverage "
            f"{100 * state['coverage']:.0f} %, correction {state['correction_rms']:.2f} m/s^2")

    @staticmethod
    def on_path(path, sample):
        """Return where the guidance ``sample`` is on ``path`` (the step's ``on_path``)."""
        if path is None:
            return None
        return OnPath(path, sample.s_q, stamp=sample.stamp_ns * 1e-9,
                      curvature=sample.curvature)

    def report(self, result):
        """Log what the step could not use (a failed profile) and a path change's drop."""
        log = self._node.get_logger()
        for note in getattr(result, 'notes', ()):
            log.error(note, throttle_duration_sec=5.0)
        if getattr(result, 'learning', None) == 'new_path':
            log.warning('learning: the path changed (another length): the learned profile '
                        'is dropped, learning the new one from scratch')

    def retuned(self, note):
        """Log a live learning.* change that dropped the profile (``note``: why; None: kept)."""
        if note:
            self._node.get_logger().warning(f'learning: {note}')

    def handed_over(self, note):
        """Log a rebuild's hand-over of what was learned (``note``: why dropped; None: kept)."""
        if note:
            self._node.get_logger().warning(f'learning, after the rebuild: {note}')

    def values(self, controller):
        """Return the learning state as /diagnostics values; saves when the period is due."""
        learner = getattr(controller, 'learner', None)
        if learner is None:
            return {'learning': 'off'}
        state = learner.summary()
        if self._period > 0.0 and time.monotonic() - self._saved_at >= self._period:
            self.save(controller)
        if not state['covered']:
            status = 'learning'
        elif state['applies']:
            status = 'applies'
        else:
            status = 'covered'
        values = {'learning': status,
                  'learning_covered': state['covered'],
                  'learning_applies': state['applies'],
                  'learning_confident': state['confident'],
                  'learning_coverage': state['coverage'],
                  'learning_residual_rms_before': state['residual_rms_before'],
                  'learning_residual_rms_after': state['residual_rms_after'],
                  'learning_correction_rms': state['correction_rms'],
                  'learning_speed_weight': state['speed_weight'],
                  'learning_speed_error_ratio': state['speed_error_ratio'],
                  'learning_samples': state['accepted'],
                  'learning_refused': state['refused'],
                  'learning_file': self._file or 'none'}
        return {k: (v if not isinstance(v, float) or math.isfinite(v) else 'nan')
                for k, v in values.items()}

    def save(self, controller):
        """Write the learned profile to learning.file (if set); a failure is logged."""
        self._saved_at = time.monotonic()
        learner = getattr(controller, 'learner', None)
        if learner is None or not self._file or not learner.accepted:
            return
        try:
            tmp = self._file + '.tmp'
            learner.save(tmp)
            os.replace(tmp, self._file)    # never a half-written profile
        except OSError as exc:
            self._node.get_logger().error(f'learning.file {self._file}: not saved ({exc})',
                                          throttle_duration_sec=30.0)

    def _on_reset(self, request, response):
        # the controller flying and the one being built (a rebuild's continue_from then
        # hands over the reset learner: the reset is not undone)
        learners = [getattr(c, 'learner', None) for c in (self._running(), self._controller)]
        learners = [x for i, x in enumerate(learners) if x is not None and x not in learners[:i]]
        if not learners:
            response.success, response.message = False, 'learning is off (learning.enabled)'
            return response
        for learner in learners:
            learner.reset()
        if self._file and os.path.exists(self._file):
            try:
                os.remove(self._file)      # a restart must not load what was dropped
            except OSError as exc:
                self._node.get_logger().error(f'learning.file {self._file}: {exc}')
        self._node.get_logger().warning('learning reset: the learned profile is dropped')
        response.success, response.message = True, 'learned profile dropped'
        return response
