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

"""ROS parameter table, shipped YAML and conversion to the core dataclasses."""

from dataclasses import fields
import math
from pathlib import Path

import pytest

from kite_mpc.nodes import parameters as params

ROOT = Path(__file__).resolve().parents[1]
YAML = ROOT / 'config' / 'kite_mpc.yaml'


@pytest.fixture(scope='module')
def shipped():
    return params.load_yaml_values(str(YAML))


def test_yaml_sets_every_declared_parameter_and_nothing_else(shipped):
    assert set(shipped) == set(params.SPEC_BY_NAME)


def test_yaml_values_have_the_declared_type(shipped):
    # rclpy refuses an int for a double parameter: floats need a decimal point.
    for name, value in shipped.items():
        assert type(value) is params.SPEC_BY_NAME[name].kind, name


def test_shipped_defaults_are_valid(shipped):
    params.check_values(shipped)


def test_yaml_comments_give_a_unit_for_every_value():
    for line in YAML.read_text().splitlines():
        if ':' in line and not line.strip().startswith('#') and not line.rstrip().endswith(':'):
            assert '# [' in line, line


def test_installed_yaml_is_the_shipped_one(shipped):
    assert params.load_yaml_values(params.default_params_file()) == shipped


def test_every_node_declares_only_known_parameters():
    for selectors in (params.PLANT_NODE, params.GUIDANCE_NODE, params.MPC_NODE,
                      params.CONTROLLER_NODE):
        assert params.select(selectors)
    with pytest.raises(KeyError):
        params.select(('mpc.no_such_thing',))


def test_mpc_node_declares_the_path_for_its_prediction_but_no_plant_parameters():
    names = {s.name for s in params.select(params.MPC_NODE)}
    assert not any(n.startswith('plant.') for n in names)
    assert 'path.shape' in names and 'kite.tether_length' in names   # mpc_prediction
    assert 'mpc.sample_period' in names and 'guidance.lookahead' in names


def test_out_of_range_value_is_refused_with_its_name_and_limit():
    with pytest.raises(params.ParameterError) as err:
        params.check_value(params.SPEC_BY_NAME['mpc.horizon'], -1.0)
    assert err.value.name == 'mpc.horizon'
    assert 'mpc.horizon' in str(err.value) and 'minimum' in str(err.value)


def test_unknown_solver_name_is_refused():
    with pytest.raises(params.ParameterError, match='mpc.solver'):
        params.check_value(params.SPEC_BY_NAME['mpc.solver'], 'cplex')


def test_non_finite_number_is_refused():
    with pytest.raises(params.ParameterError, match='not finite'):
        params.check_value(params.SPEC_BY_NAME['kite.mass'], math.nan)


def test_budget_not_shorter_than_the_period_is_refused(shipped):
    values = dict(shipped, **{'mpc.solve_budget': shipped['mpc.sample_period']})
    with pytest.raises(params.ParameterError, match='mpc.solve_budget'):
        params.check_values(values)


def test_csv_shape_needs_a_file(shipped):
    values = dict(shipped, **{'path.shape': 'csv', 'path.csv_file': ''})
    with pytest.raises(params.ParameterError, match='path.csv_file'):
        params.check_values(values)


def test_descriptor_carries_range_unit_and_read_only():
    d = params.descriptor(params.SPEC_BY_NAME['mpc.sample_period'])
    assert d.read_only
    assert '[s]' in d.description
    (rng,) = d.floating_point_range
    assert rng.from_value == pytest.approx(0.005) and rng.to_value == pytest.approx(10.0)
    d = params.descriptor(params.SPEC_BY_NAME['mpc.intervals'])
    assert not d.read_only and d.integer_range[0].from_value == 1
    d = params.descriptor(params.SPEC_BY_NAME['mpc.solver'])
    assert 'fatrop' in d.additional_constraints


def test_shipped_yaml_builds_the_kite_params(shipped):
    kite = params.kite_params(shipped)
    assert kite.mass == shipped['kite.mass']
    assert kite.psi_max == pytest.approx(math.radians(15))


@pytest.mark.parametrize('module, cls, prefix', [
    ('kite_mpc.local_model', 'KiteParams', 'kite.'),
    ('kite_mpc.path', 'PathParams', 'path.'),
    ('kite_mpc.guidance', 'GuidanceParams', 'guidance.'),
    ('kite_mpc.plant', 'PlantParams', 'plant.'),
    ('kite_mpc.mpc', 'MpcParams', 'mpc.'),
])
def test_every_core_field_is_a_ros_parameter(module, cls, prefix):
    import importlib
    klass = getattr(importlib.import_module(module), cls)
    rename = params.RENAMES.get(cls, {})
    skipped = params.NOT_PARAMETERS.get(cls, {})
    for f in fields(klass):
        if f.name in skipped:
            continue
        assert rename.get(f.name, prefix + f.name) in params.SPEC_BY_NAME, f'{cls}.{f.name}'


@pytest.mark.parametrize('builder', ['path_params', 'guidance_params', 'plant_params',
                                     'mpc_params'])
def test_shipped_yaml_builds_each_core_dataclass(shipped, builder):
    obj = getattr(params, builder)(shipped)
    assert obj is not None


def test_plant_gets_the_shared_tether_length(shipped):
    values = dict(shipped, **{'kite.tether_length': 321.0})
    assert params.plant_params(values).tether_length == 321.0


def test_on_set_callback_applies_a_valid_change(shipped):
    values = dict(shipped)
    seen = []
    cb = params.on_set_callback(values, lambda cand, changed: seen.append(changed))
    result = cb([_Param('mpc.stale_hold', 1.5)])
    assert result.successful
    assert values['mpc.stale_hold'] == 1.5 and seen == [('mpc.stale_hold',)]


def test_on_set_callback_refuses_a_failed_rebuild_and_keeps_the_old_values(shipped):
    values = dict(shipped)

    def apply(candidate, changed):
        raise params.ParameterError('mpc.intervals', 'solver build failed')
    result = params.on_set_callback(values, apply)([_Param('mpc.intervals', 7)])
    assert not result.successful and 'solver build failed' in result.reason
    assert values == shipped


def test_on_set_callback_refuses_a_budget_longer_than_the_period(shipped):
    values = dict(shipped)
    result = params.on_set_callback(values, lambda c, n: None)(
        [_Param('mpc.solve_budget', 0.2)])
    assert not result.successful and 'mpc.sample_period' in result.reason


class _Param:
    def __init__(self, name, value):
        self.name, self.value = name, value


def test_rclpy_refuses_an_out_of_range_override_at_declaration(shipped):
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    context = Context()
    rclpy.init(args=[], context=context)
    try:
        overrides = [Parameter(k, value=v) for k, v in shipped.items()]
        overrides.append(Parameter('mpc.horizon', value=-3.0))
        node = Node('parameter_probe', parameter_overrides=overrides, context=context)
        try:
            with pytest.raises(params.ParameterError) as err:
                params.declare(node, params.MPC_NODE)
            assert err.value.name == 'mpc.horizon'
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_missing_yaml_value_stops_the_declaration_with_its_name(shipped):
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    context = Context()
    rclpy.init(args=[], context=context)
    try:
        overrides = [Parameter(k, value=v) for k, v in shipped.items() if k != 'kite.mass']
        node = Node('parameter_probe', parameter_overrides=overrides, context=context)
        try:
            with pytest.raises(params.ParameterError, match="'kite.mass'.*missing"):
                params.declare(node, params.PLANT_NODE)
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_path_shape_choices_are_the_core_shapes():
    from kite_mpc.path import SHAPES
    assert set(params.SPEC_BY_NAME['path.shape'].choices) == set(SHAPES)


def test_shipped_path_is_flyable_by_the_shipped_kite(shipped):
    from kite_mpc.path import check_flyable, make_path
    path = make_path(params.path_params(shipped), shipped['kite.tether_length'])
    check_flyable(path, params.kite_params(shipped))


_CORE = [('kite_mpc.local_model', 'KiteParams', 'kite.'), ('kite_mpc.path', 'PathParams', 'path.'),
         ('kite_mpc.guidance', 'GuidanceParams', 'guidance.'),
         ('kite_mpc.plant', 'PlantParams', 'plant.'), ('kite_mpc.mpc', 'MpcParams', 'mpc.'),
         ('kite_mpc.estimator', 'EstimatorParams', 'estimator.')]


def _core_fields(module, cls, prefix):
    """Yield (field, parameter name) of a core dataclass that are ROS parameters."""
    import importlib
    klass = getattr(importlib.import_module(module), cls)
    rename = params.RENAMES.get(cls, {})
    for f in fields(klass):
        if f.name not in params.NOT_PARAMETERS.get(cls, {}):
            yield klass, f, rename.get(f.name, prefix + f.name)


@pytest.mark.parametrize('module, cls, prefix', _CORE)
def test_core_defaults_are_the_shipped_yaml(shipped, module, cls, prefix):
    """One source of defaults: a core object built with no arguments flies what ships."""
    differ = {name: (f.default, shipped[name]) for klass, f, name in
              _core_fields(module, cls, prefix) if f.default != shipped[name]}
    assert not differ, f'{cls} defaults differ from config/kite_mpc.yaml: {differ}'


@pytest.mark.parametrize('module, cls, prefix', _CORE)
def test_every_value_of_the_range_table_is_accepted_by_the_core(shipped, module, cls, prefix):
    """One range table: the core accepts each parameter's declared bounds (and choices)."""
    from dataclasses import replace
    for klass, f, name in _core_fields(module, cls, prefix):
        spec = params.SPEC_BY_NAME[name]
        base = klass(**{g.name: shipped[n] for _, g, n in _core_fields(module, cls, prefix)
                        if n in shipped})
        values = [v for v in (spec.low, spec.high) if v is not None] + list(spec.choices)
        for value in values:
            value = spec.kind(value)
            try:
                replace(base, **{f.name: value})
            except ValueError as exc:
                pytest.fail(f'{name} = {value!r} is in the range table but {cls} refuses it: '
                            f'{exc}')
