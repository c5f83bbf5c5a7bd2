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

:class:`NodeLearning` feeds the controller's learner (:mod:`kite_mpc.residual`) every
tick (in every mode, K_GL's ticks too), gives the learned speeds to the step, loads the
profile of ``learning.file`` into each controller built and saves it every
``learning.save_period`` and at close, offers the service ``~/reset_learning``
(std_srvs/Trigger: drops what was learned) and the learning state for ``/diagnostics``.
The learned residual is in the step's prediction model, so ``mpc_prediction`` shows the
learned prediction.  Bad input never raises out of here (a rate-limited log line).
"""

import math
import os
import time

from std_srvs.srv import Trigger

from kite_mpc import prediction_model, residual


class NodeLearning:
    """The learner's parameters, file, reset service and diagnostics in the mpc node."""

    def __init__(self, node, values):
        self._node = node
        self._file = str(values.get('learning.file', '') or '')
        self._period = float(values.get('learning.save_period', 0.0))
        self._saved_at = time.monotonic()
        self._controller = None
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
            learner.load(self._file)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            self._node.get_logger().warning(f'learning.file {self._file} not loaded ({exc}): '
                                            'learning from scratch')
            learner.reset()
            return
        state = learner.summary()
        self._node.get_logger().info(
            f"learned profile loaded from {self._file}: coverage "
            f"{100 * state['coverage']:.0f} %, correction {state['correction_rms']:.2f} m/s^2")

    def observe(self, controller, path, sample):
        """Feed the learner this tick's guidance sample (before the step)."""
        try:
            residual.observe_controller(controller, path, sample.s_q, sample.d, sample.eta2,
                                        sample.speed, sample.lift, sample.curvature,
                                        sample.a_bias)
        except Exception as exc:   # never the tick's end: the learner restarts its window
            learner = getattr(controller, 'learner', None)
            if learner is not None:
                learner.restart()
            self._node.get_logger().error(f'learning: sample refused ({exc})',
                                          throttle_duration_sec=5.0)

    def speeds(self, controller, path, sample, ahead):
        """Return the learned speeds of the horizon (or ``ahead``, the speed model's)."""
        try:
            return prediction_model.learned_speeds(controller, path, sample.s_q, sample.speed,
                                                   ahead)
        except (ArithmeticError, ValueError) as exc:
            self._node.get_logger().error(f'learning: no learned speeds ({exc})',
                                          throttle_duration_sec=5.0)
            return ahead

    def values(self, controller):
        """Return the learning state as /diagnostics values; saves when the period is due."""
        learner = getattr(controller, 'learner', None)
        if learner is None:
            return {'learning': 'off'}
        state = learner.summary()
        if self._period > 0.0 and time.monotonic() - self._saved_at >= self._period:
            self.save(controller)
        values = {'learning': 'active' if state['active'] else 'learning',
                  'learning_coverage': state['coverage'],
                  'learning_residual_rms_before': state['residual_rms_before'],
                  'learning_residual_rms_after': state['residual_rms_after'],
                  'learning_correction_rms': state['correction_rms'],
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
        learner = getattr(self._controller, 'learner', None)
        if learner is None:
            response.success, response.message = False, 'learning is off (learning.enabled)'
            return response
        learner.reset()
        if self._file and os.path.exists(self._file):
            try:
                os.remove(self._file)      # a restart must not load what was dropped
            except OSError as exc:
                self._node.get_logger().error(f'learning.file {self._file}: {exc}')
        self._node.get_logger().warning('learning reset: the learned profile is dropped')
        response.success, response.message = True, 'learned profile dropped'
        return response
