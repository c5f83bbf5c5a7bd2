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

Its parts stand below it, and it hands their names on (``params.load_layered``, ...):
the parameter-file reader, exactly as ``--ros-args --params-file`` reads files, is
:mod:`kite_mpc.nodes.parameter_files`; the checks of a value and of the rules tying
values are :mod:`kite_mpc.nodes.parameter_checks`; this module builds the core's
dataclasses from the values and declares them on a node.
"""

from dataclasses import dataclass, fields, replace
from typing import Dict, Iterable, Mapping

# what this module hands on: params.SPECS, params.check_values, params.load_layered, ...
from kite_mpc.nodes.parameter_checks import (  # noqa: F401
    check_type, check_value, check_values, CORE, core_class, core_parameter_names,
    NOT_PARAMETERS, ParameterError, RENAMES)
from kite_mpc.nodes.parameter_files import (  # noqa: F401
    check_sections, closest, declared_by, default_params_file, EVALUATED_NODES,
    is_ros_parameter, load_layered, load_yaml_values, merged_sections, node_fqn,
    node_overrides, NODES, ParameterFileError, read_parameter_files, read_sections,
    resolve_data_file, ros_parameter_names, Section, section_matches, unknown_name_reason,
    warn_unknown_overrides)
from kite_mpc.nodes.parameter_table import (  # noqa: F401
    CONTROLLER_NODE, EXCITE_NODE, GUIDANCE_NODE, KITE, LINK_NODE, LIVE, MPC_NODE, PLANT_NODE,
    REBUILD, STEERING_NODE, select, Spec, SPEC_BY_NAME, SPECS, START)


# -- conversion to the core dataclasses (the one place) --------------------------------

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


def _build_core(name: str, values: Mapping[str, object]):
    """Construct the core dataclass ``name`` from its parameters."""
    return _build(core_class(name), values, CORE[name][1], RENAMES.get(name))


def kite_params(values):
    """Return the core KiteParams from the kite.* parameters."""
    return _build_core('KiteParams', values)


def path_params(values):
    """Return the core PathParams from the path.* parameters."""
    values = dict(values)
    if values.get('path.csv_file'):
        values['path.csv_file'] = resolve_data_file(values['path.csv_file'])
    return _build_core('PathParams', values)


def guidance_params(values):
    """Return the core GuidanceParams from the guidance.* parameters."""
    return _build_core('GuidanceParams', values)


def estimator_params(values):
    """Return the core EstimatorParams from the estimator.* parameters."""
    return _build_core('EstimatorParams', values)


def plant_params(values):
    """Return the core PlantParams from the plant.* parameters and kite.tether_length."""
    return _build_core('PlantParams', values)


def mpc_params(values):
    """Return the core MpcParams from mpc.*, guidance.saturation and learning.*."""
    return replace(_build_core('MpcParams', values),
                   learning=_build_core('LearningParams', values))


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
    warn_unknown_overrides(node)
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
