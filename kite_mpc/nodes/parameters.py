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
Declare kite_mpc's ROS parameters on a node and turn them into the core's dataclasses.

The ONE place where parameters are declared (a ParameterDescriptor from the range table
:mod:`kite_mpc.nodes.parameter_table`, re-exported here), checked, loaded from the YAML
and converted; the values live in ``config/kite_mpc.yaml`` (the single source of
defaults): a node declares its parameters typed and without a default, so a parameter
missing from the YAML stops the node with its name. rclpy is imported only inside the
functions that need it, so the rest can be used (and tested) without a ROS context.
"""

from dataclasses import dataclass, fields
import math
import os
from typing import Dict, Iterable, Mapping

# the range table; its names are re-exported (params.SPECS, params.MPC_NODE, ...)
from kite_mpc.nodes.parameter_table import (  # noqa: F401
    CONTROLLER_NODE, GUIDANCE_NODE, KITE, LIVE, MPC_NODE, PLANT_NODE, REBUILD, select, Spec,
    SPEC_BY_NAME, SPECS, START)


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


# -- the installed YAML ------------------------------------------------------------------

def default_params_file() -> str:
    """Return the installed share/kite_mpc/config/kite_mpc.yaml (the defaults)."""
    from ament_index_python.packages import get_package_share_directory
    return os.path.join(get_package_share_directory('kite_mpc'), 'config', 'kite_mpc.yaml')


def load_yaml_values(path: str) -> Dict[str, object]:
    """Return the ``/**: ros__parameters`` mapping of a kite_mpc YAML, with dotted names."""
    import yaml
    with open(path) as handle:
        doc = yaml.safe_load(handle) or {}
    section = (doc.get('/**') or {}).get('ros__parameters') or {}
    flat: Dict[str, object] = {}

    def walk(prefix, node):
        for key, value in node.items():
            name = f'{prefix}{key}'
            if isinstance(value, dict):
                walk(name + '.', value)
            else:
                flat[name] = value
    walk('', section)
    return flat


# -- conversion to the core dataclasses (the one place) --------------------------------

def load_layered(base: str, overlay: str = '') -> Dict[str, object]:
    """
    Return the values of the YAML ``base``, then what ``overlay`` sets (if another file).

    As the executables read a ``--params-file`` over the shipped kite_mpc.yaml: a partial
    overlay such as config/realistic_kite.yaml changes only what it names.
    """
    values = load_yaml_values(base) if base else {}
    if overlay and (not base or os.path.abspath(overlay) != os.path.abspath(base)):
        values.update(load_yaml_values(overlay))
    return values


def _build(cls, values: Mapping[str, object], prefix: str, rename=None):
    """Construct ``cls`` from the parameters ``prefix + field`` (or ``rename[field]``)."""
    rename = rename or {}
    kwargs = {}
    for f in fields(cls):
        key = rename.get(f.name, prefix + f.name)
        if key in values:
            kwargs[f.name] = values[key]
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise ParameterError(prefix.rstrip('.') or cls.__name__, str(exc)) from exc


#: core dataclass fields that are not ROS parameters, and why (checked by the tests).
NOT_PARAMETERS = {
    'PlantParams': {},
    'PathParams': {},
    'GuidanceParams': {},
    'MpcParams': {'switch_interval': 'process-wide GIL switch interval: every kite_mpc '
                                     'process sets it (runtime.SWITCH_INTERVAL)'},
    'KiteParams': {},
    'EstimatorParams': {},
}

#: core field -> parameter name where they differ from '<group>.<field>'.
RENAMES = {
    'PlantParams': {'tether_length': 'kite.tether_length'},
    'MpcParams': {'guidance_saturation': 'guidance.saturation'},
}


def kite_params(values):
    """Return the core KiteParams from the kite.* parameters."""
    from kite_mpc.local_model import KiteParams
    return _build(KiteParams, values, 'kite.')


def resolve_data_file(name: str) -> str:
    """Return ``name`` as given if it exists, else the file of that name in share config."""
    if not name or os.path.isabs(name) or os.path.exists(name):
        return name
    try:
        candidate = os.path.join(os.path.dirname(default_params_file()), name)
    except Exception:  # package not installed: leave the name for the error message
        return name
    return candidate if os.path.exists(candidate) else name


def path_params(values):
    """Return the core PathParams from the path.* parameters."""
    from kite_mpc.path import PathParams
    values = dict(values)
    if values.get('path.csv_file'):
        values['path.csv_file'] = resolve_data_file(values['path.csv_file'])
    return _build(PathParams, values, 'path.')


def guidance_params(values):
    """Return the core GuidanceParams from the guidance.* parameters."""
    from kite_mpc.guidance import GuidanceParams
    return _build(GuidanceParams, values, 'guidance.')


def estimator_params(values):
    """Return the core EstimatorParams from the estimator.* parameters."""
    from kite_mpc.estimator import EstimatorParams
    return _build(EstimatorParams, values, 'estimator.')


def plant_params(values):
    """Return the core PlantParams from the plant.* parameters and kite.tether_length."""
    from kite_mpc.plant import PlantParams
    return _build(PlantParams, values, 'plant.', RENAMES['PlantParams'])


def mpc_params(values):
    """Return the core MpcParams from the mpc.* parameters and guidance.saturation."""
    from kite_mpc.mpc import MpcParams
    return _build(MpcParams, values, 'mpc.', RENAMES['MpcParams'])


def manual_params(values):
    """Return the core ManualParams from the manual.* parameters."""
    from kite_mpc.command_output import ManualParams
    return _build(ManualParams, values, 'manual.')


def envelope_params(values):
    """Return the core EnvelopeParams from the envelope.* parameters."""
    from kite_mpc.command_output import EnvelopeParams
    return _build(EnvelopeParams, values, 'envelope.')


def output_params(values):
    """
    Return the core OutputParams (kite_mpc.command_output) of the mpc node's values.

    kite.psi_max, kite.roll_rate_max, kite.tether_length, mpc.sample_period,
    mpc.state_timeout and the manual.* and envelope.* groups.
    """
    from kite_mpc.command_output import OutputParams
    manual, envelope = manual_params(values), envelope_params(values)
    try:
        return OutputParams.make(kite_params(values), values['kite.tether_length'],
                                 values['mpc.sample_period'], values['mpc.state_timeout'],
                                 manual, envelope)
    except ValueError as exc:
        raise ParameterError('envelope', str(exc)) from exc


@dataclass(frozen=True)
class InputSettings:
    """How a node screens the messages it receives."""

    max_future_stamp: float   # [s] newest acceptable stamp ahead of the local clock


@dataclass(frozen=True)
class MpcNodeSettings:
    """Timing of the MPC node (not part of the OCP)."""

    sample_period: float      # [s] delta: timer period, one roll_cmd per period
    solve_budget: float       # [s] solver time allowed per tick
    state_timeout: float      # [s] guidance older than this is stale
    stale_hold: float         # [s] hold K_GL this long after the timeout, then loiter
    stale_roll: float         # [rad] loiter roll magnitude (0 = wings level)
    publish_at_deadline: bool  # [-] publish at tick + solve_budget, not when ready
    record_file: str          # [-] CSV path, '' = off
    trigger: str = 'locked'   # [-] timer | locked | guidance (see mpc.trigger)
    trigger_window: float = 0.03  # [s] trigger guidance: wait for guidance this long
    lock_margin: float = 0.002    # [s] trigger locked: tick this long after the arrival


@dataclass(frozen=True)
class VisualSettings:
    """What the guidance node publishes for rviz."""

    path_points: int          # [-] poses in reference_path
    trail_length: int         # [-] poses kept in kite_trail
    trail_period: float       # [s] kite_trail period


def input_settings(values) -> InputSettings:
    """Return the InputSettings from the input.* parameters."""
    return InputSettings(max_future_stamp=values['input.max_future_stamp'])


def mpc_node_settings(values) -> MpcNodeSettings:
    """Return the MpcNodeSettings from the mpc.* timing parameters and record_file."""
    check_values({k: values[k] for k in ('mpc.solve_budget', 'mpc.sample_period',
                                         'mpc.trigger_window', 'mpc.lock_margin')})
    return MpcNodeSettings(sample_period=values['mpc.sample_period'],
                           solve_budget=values['mpc.solve_budget'],
                           state_timeout=values['mpc.state_timeout'],
                           stale_hold=values['mpc.stale_hold'],
                           stale_roll=values['mpc.stale_roll'],
                           publish_at_deadline=values['mpc.publish_at_deadline'],
                           record_file=values['record_file'], trigger=values['mpc.trigger'],
                           trigger_window=values['mpc.trigger_window'],
                           lock_margin=values['mpc.lock_margin'])


def visual_settings(values) -> VisualSettings:
    """Return the VisualSettings from the visual.* parameters."""
    return VisualSettings(path_points=values['visual.path_points'],
                          trail_length=values['visual.trail_length'],
                          trail_period=values['visual.trail_period'])


# -- ROS side -----------------------------------------------------------------------------

def descriptor(spec: Spec):
    """Return the rcl_interfaces ParameterDescriptor of ``spec`` (with its range)."""
    from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                    ParameterType)
    ptype = {float: ParameterType.PARAMETER_DOUBLE, int: ParameterType.PARAMETER_INTEGER,
             bool: ParameterType.PARAMETER_BOOL, str: ParameterType.PARAMETER_STRING}[spec.kind]
    desc = ParameterDescriptor(name=spec.name, type=ptype, description=spec.text(),
                               read_only=spec.change == START)
    if spec.choices:
        desc.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    if spec.kind is float and spec.low is not None:
        desc.floating_point_range = [FloatingPointRange(
            from_value=float(spec.low), to_value=float(spec.high), step=0.0)]
    if spec.kind is int and spec.low is not None:
        desc.integer_range = [IntegerRange(
            from_value=int(spec.low), to_value=int(spec.high), step=1)]
    return desc


def declare(node, selectors: Iterable[str]) -> Dict[str, object]:
    """
    Declare the node's parameters (values from the YAML / overrides) and return them.

    Raises ParameterError naming the parameter when a value is missing, of the wrong
    type or out of range.
    """
    from rclpy.exceptions import (InvalidParameterTypeException,
                                  InvalidParameterValueException)
    from rclpy.parameter import Parameter
    values = {}
    for spec in select(selectors):
        ptype = {float: Parameter.Type.DOUBLE, int: Parameter.Type.INTEGER,
                 bool: Parameter.Type.BOOL, str: Parameter.Type.STRING}[spec.kind]
        try:
            param = node.declare_parameter(spec.name, ptype, descriptor(spec))
        except InvalidParameterValueException as exc:
            raise ParameterError(spec.name, _range_reason(spec, exc)) from exc
        except InvalidParameterTypeException as exc:
            raise ParameterError(spec.name, f'expected {spec.kind.__name__} '
                                            f'(write floats with a decimal point): {exc}') from exc
        if param.type_ == Parameter.Type.NOT_SET:
            raise ParameterError(spec.name, 'has no value: it is missing from the parameter '
                                            'file (config/kite_mpc.yaml)')
        values[spec.name] = param.value
    check_values(values)
    return values


def _range_reason(spec: Spec, exc) -> str:
    lim = f' (allowed {spec.low!r} .. {spec.high!r} [{spec.unit}])' if spec.low is not None else ''
    return f'value out of range{lim}: {exc}'


def on_set_callback(values: Dict[str, object], apply):
    """
    Return an on-set-parameters callback for a node whose current values are ``values``.

    The callback checks the candidate set (a copy of ``values`` with the changes), then
    calls ``apply(candidate, changed_names)``, which rebuilds and swaps what the change
    affects or raises ParameterError / ValueError. Only then ``values`` is updated; on any
    error the change is refused with the reason and nothing is altered.
    """
    from rcl_interfaces.msg import SetParametersResult

    def callback(params):
        candidate = dict(values)
        changed = []
        for p in params:
            if p.name in candidate:
                candidate[p.name] = p.value
                changed.append(p.name)
        if not changed:
            return SetParametersResult(successful=True)
        try:
            check_values({k: candidate[k] for k in candidate})
            apply(candidate, tuple(changed))
        except Exception as exc:  # any build failure refuses the change, never crashes
            return SetParametersResult(successful=False, reason=str(exc))
        values.update(candidate)
        return SetParametersResult(successful=True)
    return callback
