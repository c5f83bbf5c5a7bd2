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
What a parameter value must be: its spec's type and range, and the rules tying values.

ROS-free (the range table, :mod:`kite_mpc.nodes.parameter_table`, and plain Python), so
the evaluation and the campaigns check values without a node. Also the map from the core
dataclasses to the parameters they are built from (:data:`CORE`,
:func:`core_parameter_names`), which the reader (:mod:`kite_mpc.nodes.parameter_files`)
and the builders (:mod:`kite_mpc.nodes.parameters`) share.
"""

from dataclasses import fields
import math
from typing import Mapping

from kite_mpc.nodes.parameter_table import Spec, SPEC_BY_NAME


class ParameterError(ValueError):
    """A parameter value that cannot be used: carries the parameter name and the reason."""

    def __init__(self, name: str, reason: str):
        super().__init__(f"parameter '{name}': {reason}")
        self.name = name
        self.reason = reason


def check_value(spec: Spec, value) -> None:
    """Raise ParameterError unless ``value`` has the spec's type and lies in its range."""
    if spec.kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, spec.kind) or (spec.kind is int and isinstance(value, bool)):
        raise ParameterError(spec.name, f'expected {spec.kind.__name__}, got {value!r}')
    if spec.kind in (float, int):
        if not math.isfinite(value):
            raise ParameterError(spec.name, f'{value!r} is not finite')
        if spec.low is not None and value < spec.low:
            raise ParameterError(spec.name, f'{value!r} is below the minimum {spec.low!r} '
                                            f'[{spec.unit}]')
        if spec.high is not None and value > spec.high:
            raise ParameterError(spec.name, f'{value!r} is above the maximum {spec.high!r} '
                                            f'[{spec.unit}]')
    if spec.choices and value not in spec.choices:
        raise ParameterError(spec.name, f"{value!r} is not one of {', '.join(spec.choices)}")


#: times that must fit in one MPC period, and why (check_values)
_WITHIN_PERIOD = (('mpc.solve_budget', ': the tick must publish within its period'),
                  ('mpc.trigger_window', ': one command per period'),
                  ('mpc.lock_margin', ''))


def check_values(values: Mapping[str, object]) -> None:
    """Check every value against its spec and the rules that tie parameters together."""
    for name, value in values.items():
        check_value(SPEC_BY_NAME[name], value)
    for name, why in _WITHIN_PERIOD:
        if name in values and 'mpc.sample_period' in values:
            if values[name] >= values['mpc.sample_period']:
                raise ParameterError(
                    name, f"{values[name]!r} s must be shorter than mpc.sample_period "
                          f"({values['mpc.sample_period']!r} s){why}")
    if 'mpc.stale_roll' in values and 'kite.psi_max' in values:
        if values['mpc.stale_roll'] > values['kite.psi_max']:
            raise ParameterError('mpc.stale_roll', f"{values['mpc.stale_roll']!r} rad exceeds "
                                                   f"kite.psi_max ({values['kite.psi_max']!r})")
    if 'envelope.loiter_roll' in values and 'kite.psi_max' in values:
        if values['envelope.loiter_roll'] > values['kite.psi_max']:
            raise ParameterError('envelope.loiter_roll',
                                 f"{values['envelope.loiter_roll']!r} rad exceeds "
                                 f"kite.psi_max ({values['kite.psi_max']!r})")
    if values.get('path.shape') == 'csv' and not values.get('path.csv_file'):
        raise ParameterError('path.csv_file', "must name a file when path.shape is 'csv'")


def check_type(spec: Spec, value, where: str = '') -> None:
    """Raise ParameterError unless ``value`` has exactly the spec's type (as rclpy wants)."""
    if type(value) is not spec.kind:
        raise ParameterError(spec.name, f'{"in " + where + ": " if where else ""}expected '
                                        f'{spec.kind.__name__}, got {value!r}'
                                        + (' (write floats with a decimal point)'
                                           if spec.kind is float else ''))
    check_value(spec, value)


#: core dataclass fields that are not ROS parameters, and why (checked by the tests).
NOT_PARAMETERS = {
    'PlantParams': {},
    'PathParams': {},
    'GuidanceParams': {},
    'MpcParams': {'switch_interval': 'process-wide GIL switch interval: every kite_mpc '
                                     'process sets it (runtime.SWITCH_INTERVAL)',
                  'learning': 'the learning.* group (LearningParams)'},
    'LearningParams': {},
    'KiteParams': {},
    'EstimatorParams': {},
}

#: core field -> parameter name where they differ from '<group>.<field>'.
RENAMES = {
    'PlantParams': {'tether_length': 'kite.tether_length'},
    'MpcParams': {'guidance_saturation': 'guidance.saturation'},
}

#: the core dataclasses the builders below fill: class -> (module, parameter group).
CORE = {
    'KiteParams': ('kite_mpc.local_model', 'kite.'),
    'PathParams': ('kite_mpc.path', 'path.'),
    'GuidanceParams': ('kite_mpc.guidance', 'guidance.'),
    'EstimatorParams': ('kite_mpc.estimator', 'estimator.'),
    'PlantParams': ('kite_mpc.plant', 'plant.'),
    'MpcParams': ('kite_mpc.mpc', 'mpc.'),
    'LearningParams': ('kite_mpc.residual', 'learning.'),
}


def core_class(name: str):
    """Return the core dataclass ``name`` (a key of CORE); imported on first use."""
    import importlib
    return getattr(importlib.import_module(CORE[name][0]), name)


def core_parameter_names() -> frozenset:
    """Return the parameters the core dataclasses are built from (what the evaluation flies)."""
    names = set()
    for name, (_, prefix) in CORE.items():
        try:
            klass = core_class(name)
        except ImportError:  # kite_mpc.mpc without CasADi: the evaluation has no MPC
            continue
        rename = RENAMES.get(name, {})
        names.update(rename.get(f.name, prefix + f.name) for f in fields(klass)
                     if f.name not in NOT_PARAMETERS.get(name, {}))
    return frozenset(names)
