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
The launch file starts plant, guidance and mpc with the shipped YAML.

The pinned environment has no ``launch`` / ``launch_ros`` (they come with a full ROS
install), so the launch file is executed here against recording stand-ins of the few
launch classes it uses: what it asks launch to start is checked, not how launch does it.
"""

import importlib.util
import os
from pathlib import Path
import sys
import types

from ament_index_python.packages import get_package_prefix, get_package_share_directory
import pytest

LAUNCH = Path(get_package_share_directory('kite_mpc')) / 'launch' / 'kite_mpc.launch.py'


class _Recorder:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration(_Recorder):
    def __init__(self, name, *args, **kwargs):
        super().__init__(name, *args, **kwargs)
        self.name = name


class _PythonExpression(_Recorder):
    def __init__(self, parts):
        super().__init__(parts)
        self.parts = parts


class _UnlessCondition(_Recorder):
    def __init__(self, predicate):
        super().__init__(predicate)
        self.predicate = predicate


@pytest.fixture(scope='module')
def description():
    modules = {
        'launch': types.ModuleType('launch'),
        'launch.actions': types.ModuleType('launch.actions'),
        'launch.conditions': types.ModuleType('launch.conditions'),
        'launch.substitutions': types.ModuleType('launch.substitutions'),
        'launch_ros': types.ModuleType('launch_ros'),
        'launch_ros.actions': types.ModuleType('launch_ros.actions'),
    }
    modules['launch'].LaunchDescription = lambda entities: list(entities)
    modules['launch.actions'].DeclareLaunchArgument = type('DeclareLaunchArgument',
                                                           (_Recorder,), {})
    modules['launch.conditions'].UnlessCondition = _UnlessCondition
    modules['launch.substitutions'].LaunchConfiguration = _LaunchConfiguration
    modules['launch.substitutions'].PythonExpression = _PythonExpression
    modules['launch_ros.actions'].Node = type('Node', (_Recorder,), {})
    saved = {k: sys.modules.get(k) for k in modules}
    sys.modules.update(modules)
    try:
        spec = importlib.util.spec_from_file_location('kite_mpc_launch', LAUNCH)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module.generate_launch_description()
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


def _nodes(description):
    return [e for e in description if type(e).__name__ == 'Node']


def _arguments(description):
    return {e.args[0]: e.kwargs for e in description if type(e).__name__ ==
            'DeclareLaunchArgument'}


def test_launch_starts_plant_guidance_and_mpc_as_separate_processes(description):
    nodes = _nodes(description)
    assert sorted(n.kwargs['executable'] for n in nodes) == ['guidance', 'mpc', 'plant']
    for n in nodes:
        assert n.kwargs['package'] == 'kite_mpc'
        exe = Path(get_package_prefix('kite_mpc')) / 'lib' / 'kite_mpc' / n.kwargs['executable']
        assert exe.is_file() and os.access(exe, os.X_OK), exe


def test_launch_passes_the_params_file_argument_defaulting_to_the_shipped_yaml(description):
    args = _arguments(description)
    default = Path(args['params_file']['default_value'])
    assert default == Path(get_package_share_directory('kite_mpc')) / 'config' / 'kite_mpc.yaml'
    assert default.is_file()
    for n in _nodes(description):
        assert n.kwargs['parameters'][0].name == 'params_file'


def test_launch_skips_the_plant_for_an_external_kite(description):
    args = _arguments(description)
    assert args['external_kite']['default_value'] == 'false'
    by_exe = {n.kwargs['executable']: n for n in _nodes(description)}
    assert by_exe['plant'].kwargs['condition'].predicate.name == 'external_kite'
    assert 'condition' not in by_exe['guidance'].kwargs
    assert 'condition' not in by_exe['mpc'].kwargs


def test_launch_arms_the_mpc_node_by_itself_on_the_simulated_kite_only(description):
    by_exe = {n.kwargs['executable']: n for n in _nodes(description)}
    for name in ('plant', 'guidance'):
        assert len(by_exe[name].kwargs['parameters']) == 1
    params_file, extra = by_exe['mpc'].kwargs['parameters']
    expression = extra['autostart']
    text = ''.join(p if isinstance(p, str) else f'<{p.name}>' for p in expression.parts)
    assert text == "'<external_kite>'.lower() != 'true'"
    for value, autostart in (('true', False), ('True', False), ('false', True)):
        assert eval(text.replace('<external_kite>', value)) is autostart   # noqa: S307


def test_launch_puts_every_node_in_the_namespace_argument(description):
    for n in _nodes(description):
        assert n.kwargs['namespace'].name == 'namespace'
