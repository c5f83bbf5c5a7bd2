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
Parameter files read as ``--ros-args --params-file`` reads them; typos caught.

The reader (``kite_mpc.nodes.parameters``) is compared with what rclpy itself gives a
node; the evaluation (``evaluate --config``) and the mpc_step benchmark refuse a name no
kite_mpc node declares (exit 2, with the closest name); a running node WARNs about it;
and the ``ros2 param dump`` of every running node reads back with the same values.
"""

import math
from pathlib import Path
import signal
import subprocess
import sys

import pytest
import yaml

from kite_mpc.evaluation import cli
from kite_mpc.evaluation import scenarios as sc
from kite_mpc.nodes import parameters as params

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_FILE = params.default_params_file()
SHIPPED = params.load_yaml_values(SHIPPED_FILE)


# -- helpers ---------------------------------------------------------------------------

def insert_dict(tree, key, value):
    """Nest ``key`` by its dots into ``tree`` (ros2param/verb/dump.py's insert_dict)."""
    head, dot, rest = key.partition('.')
    if dot:
        insert_dict(tree.setdefault(head, {}), rest, value)
    else:
        tree[key] = value


def param_yaml(sections):
    """Return a parameter file: {node name: {dotted name: value}} -> YAML text."""
    doc = {}
    for key, values in sections.items():
        tree = {}
        for name, value in values.items():
            insert_dict(tree, name, value)
        doc[key] = {'ros__parameters': tree}
    return yaml.dump(doc, default_flow_style=False, sort_keys=False)


def write(tmp_path, name, sections):
    path = tmp_path / name
    path.write_text(param_yaml(sections))
    return str(path)


def only_declared_by(node):
    """Return the names ``node`` declares and no other evaluated node does, in table order."""
    others = set().union(*(params.declared_by(n) for n in params.EVALUATED_NODES if n != node))
    return [s.name for s in params.SPECS if s.name in params.declared_by(node) - others]


def shared_by(*nodes):
    """Return the names every one of ``nodes`` declares, in table order."""
    return [s.name for s in params.SPECS
            if all(s.name in params.declared_by(n) for n in nodes)]


def changed(names, factor=1.25):
    """Return (name, value): the first float of ``names`` whose shipped value x factor is valid."""
    for name in names:
        spec = params.SPEC_BY_NAME[name]
        if spec.kind is not float or SHIPPED[name] == 0.0:
            continue
        value = SHIPPED[name] * factor
        try:
            params.check_values(dict(SHIPPED, **{name: value}))
        except params.ParameterError:
            continue
        return name, value
    raise AssertionError(f'no float among {names} can be changed by {factor}')


def typo_of(name):
    """Return ``name`` with two letters of its last part swapped (a typo)."""
    head, _, last = name.rpartition('.')
    i = len(last) // 2
    last = last[:i - 1] + last[i] + last[i - 1] + last[i + 1:]
    return f'{head}.{last}' if head else last


# -- the reader is rclpy's ------------------------------------------------------------

#: files whose sections an rclpy node in a namespace sees: order, wildcards, names with
#: and without a leading '/', several files (names need not be kite_mpc's here)
_FILES = {
    'node_first': {'/mpc': {'g.a': 5.0}, '/**': {'g.a': 2.0, 'g.b': 'x'}},
    'wild': {'/**': {'g.a': 4.0}, 'mpc': {'g.c': 7.0}, '/*/mpc': {'g.d': 0.9},
             '/**/mpc': {'g.e': 1.1}, '/kite1/mpc': {'g.f': 3}, '/guidance': {'g.a': 9.0}},
}


@pytest.mark.parametrize('namespace', ['', '/kite1', '/kite1/deep'])
@pytest.mark.parametrize('order', [('node_first',), ('wild',), ('node_first', 'wild'),
                                   ('wild', 'node_first')])
def test_a_node_gets_from_the_files_exactly_what_rclpy_gives_it(tmp_path, namespace, order):
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    files = [write(tmp_path, f'{name}.yaml', _FILES[name]) for name in order]
    context = Context()
    rclpy.init(args=['x', '--ros-args'] + [a for f in files for a in ('--params-file', f)],
               context=context)
    try:
        node = Node('mpc', namespace=namespace or '/', context=context)
        ros = {n: p.value for n, p in node._parameter_overrides.items()}
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    mine = {n: v for n, (v, _) in params.node_overrides(files, params.node_fqn('mpc', namespace))
            .items()}
    assert mine == ros
    assert ros   # the case says something


def test_ros_own_parameters_of_a_bare_node_are_known():
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    context = Context()
    rclpy.init(args=[], context=context)
    try:
        node = Node('bare', context=context)
        names = node.list_parameters([], 0).names
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    assert 'use_sim_time' in names
    assert all(params.is_ros_parameter(n) for n in names), names
    assert not any(params.is_ros_parameter(s.name) for s in params.SPECS)


# -- the evaluation ---------------------------------------------------------------------

def test_node_section_overrides_the_wildcard_in_the_evaluation_in_either_order(tmp_path):
    name, node_value = changed(only_declared_by('mpc'), 1.25)
    _, wild_value = changed([name], 0.8)
    for sections in ({'/**': {name: wild_value}, '/mpc': {name: node_value}},
                     {'/mpc': {name: node_value}, '/**': {name: wild_value}}):
        values = params.load_layered(SHIPPED_FILE, write(tmp_path, 'f.yaml', sections))
        assert values[name] == node_value
    # what load_setup (evaluate --config) builds: the horizon of the OCP
    setup = sc.load_setup(write(tmp_path, 'h.yaml', {'/**': {'mpc.horizon': 1.5},
                                                     '/mpc': {'mpc.horizon': 2.5}}))
    assert setup.mpc.horizon == 2.5


def test_several_files_apply_in_order(tmp_path):
    name, first = changed(only_declared_by('guidance'), 1.25)
    _, second = changed([name], 0.8)
    a = write(tmp_path, 'a.yaml', {'/**': {name: first}})
    b = write(tmp_path, 'b.yaml', {'/guidance': {name: second}})
    assert params.load_layered(SHIPPED_FILE, a, b)[name] == second
    assert params.load_layered(SHIPPED_FILE, b, a)[name] == second   # /guidance after /**
    c = write(tmp_path, 'c.yaml', {'/**': {name: second}})
    assert params.load_layered(SHIPPED_FILE, a, c)[name] == second
    assert params.load_layered(SHIPPED_FILE, c, a)[name] == first


def test_wildcard_and_namespaced_sections_reach_the_nodes_they_match(tmp_path):
    name, value = changed(only_declared_by('mpc'))
    for key in ('/**/mpc', '/*/mpc', '/kite1/mpc', 'kite1/mpc'):
        f = write(tmp_path, 'w.yaml', {key: {name: value}})
        assert params.load_layered(SHIPPED_FILE, f, namespace='/kite1')[name] == value, key
    f = write(tmp_path, 'w.yaml', {'/**/mpc': {name: value}, 'mpc': {}})
    assert params.load_layered(SHIPPED_FILE, f)[name] == value


def test_a_namespaced_section_without_its_namespace_exits_2_with_the_hint(tmp_path, capsys):
    name, value = changed(only_declared_by('mpc'))
    f = write(tmp_path, 'ns.yaml', {'/kite1/mpc': {name: value}})
    assert cli.main(['--out', str(tmp_path / 'out'), '--config', f]) == 2
    err = capsys.readouterr().err
    assert "'/kite1/mpc'" in err and '--namespace /kite1' in err
    assert sc.load_setup(f, namespace='/kite1') is not None


@pytest.mark.parametrize('section', ['/**', '/mpc', 'mpc'])
def test_a_typo_exits_2_naming_it_and_the_closest_name(tmp_path, capsys, section):
    name = max(sorted(params.declared_by('mpc')), key=len)
    typo = typo_of(name)
    assert typo not in params.SPEC_BY_NAME
    f = write(tmp_path, 'typo.yaml', {section: {typo: SHIPPED[name]}})
    assert cli.main(['--out', str(tmp_path / 'out'), '--config', f]) == 2
    err = capsys.readouterr().err
    assert f"'{typo}'" in err and f"did you mean '{name}'" in err and section in err
    assert not (tmp_path / 'out').exists()


def test_a_name_in_the_section_of_a_node_that_does_not_declare_it_exits_2(tmp_path, capsys):
    name = only_declared_by('mpc')[0]
    f = write(tmp_path, 'misplaced.yaml', {'/plant': {name: SHIPPED[name]}})
    assert cli.main(['--out', str(tmp_path / 'out'), '--config', f]) == 2
    err = capsys.readouterr().err
    assert f"'{name}'" in err and 'plant' in err and 'declared by mpc' in err


def test_a_section_for_no_kite_mpc_node_exits_2(tmp_path, capsys):
    name = only_declared_by('mpc')[0]
    f = write(tmp_path, 'other.yaml', {'/mcp': {name: SHIPPED[name]}})
    assert cli.main(['--out', str(tmp_path / 'out'), '--config', f]) == 2
    assert "did you mean '/mpc'" in capsys.readouterr().err


def test_two_nodes_given_different_values_exit_2_naming_both(tmp_path, capsys):
    name, value = changed(shared_by('plant', 'guidance', 'mpc'))
    f = write(tmp_path, 'split.yaml', {'/plant': {name: value}})
    assert cli.main(['--out', str(tmp_path / 'out'), '--config', f]) == 2
    err = capsys.readouterr().err
    assert f"'{name}'" in err and 'plant node' in err and 'guidance node' in err
    # the same value for every node is fine
    f = write(tmp_path, 'alike.yaml', {'/**': {name: value}})
    assert params.load_layered(SHIPPED_FILE, f)[name] == value


def test_nodes_may_differ_in_a_shared_name_the_core_does_not_use(tmp_path):
    core = params.core_parameter_names()
    name, value = changed([n for n in shared_by('guidance', 'mpc') if n not in core])
    f = write(tmp_path, 'diag.yaml', {'/mpc': {name: value}})
    values = params.load_layered(SHIPPED_FILE, f)
    assert values[name] == SHIPPED[name]      # one value: the first node's (guidance)
    assert 'kite.mass' in core and 'mpc.horizon' in core and name not in core


def test_a_float_written_as_an_int_exits_2_as_the_node_refuses_it(tmp_path, capsys):
    name = next(n for n in only_declared_by('mpc') if params.SPEC_BY_NAME[n].kind is float
                and float(SHIPPED[n]).is_integer())
    f = write(tmp_path, 'int.yaml', {'/**': {name: int(SHIPPED[name])}})
    assert cli.main(['--out', str(tmp_path / 'out'), '--config', f]) == 2
    assert 'decimal point' in capsys.readouterr().err


def test_nested_namespace_keys_are_refused_with_the_form_to_write(tmp_path):
    path = tmp_path / 'nested.yaml'
    path.write_text('kite1:\n  mpc:\n    ros__parameters:\n      mpc: {horizon: 1.0}\n')
    with pytest.raises(params.ParameterFileError, match='/kite1/mpc'):
        params.load_layered(SHIPPED_FILE, str(path))


def test_the_mpc_step_benchmark_exits_2_on_a_typo(tmp_path):
    name = max(sorted(params.declared_by('mpc')), key=len)
    f = write(tmp_path, 'typo.yaml', {'/**': {typo_of(name): SHIPPED[name]}})
    run = subprocess.run([sys.executable, str(ROOT / 'benchmarks' / 'mpc_step.py'),
                          '--quick', '--params-file', f], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 2, run.stdout + run.stderr
    assert f"did you mean '{name}'" in run.stderr


# -- running nodes: WARN, node sections, dump round trip -------------------------------

NAMESPACE = '/it_param_files'
#: the nodes the controller process runs (without bag_file): the ones dumped
CONTROLLER_NODES = ('plant', 'guidance', 'mpc', 'controller')


@pytest.fixture(scope='module')
def running(ros, tmp_path_factory):
    """Start the controller (plant, guidance, mpc, controller nodes) with three files."""
    from ros_processes import Probe, RosProcess
    folder = tmp_path_factory.mktemp('param_files')
    own = {n: only_declared_by(n) for n in params.EVALUATED_NODES}
    assert 'mpc.solve_budget' in own['mpc'] and 'guidance.reacquire_distance' in own['guidance']
    assert 'plant.seed' in own['plant']
    assert 'diagnostics.period' in shared_by('plant', 'guidance', 'mpc')
    assert 'status_period' in params.declared_by('controller')
    typo = typo_of('mpc.solve_budget')
    first = write(folder, 'first.yaml', {
        f'{NAMESPACE}/mpc': {'mpc.solve_budget': 0.025},     # before /** and still wins
        '/**': {'mpc.solve_budget': 0.015, 'diagnostics.period': 1.5},
        '/**/guidance': {'guidance.reacquire_distance': 12.5},
        '/*/plant': {'plant.seed': 7},
        f'{NAMESPACE}/controller': {'status_period': 2.5}})
    second = write(folder, 'second.yaml', {'/**': {'diagnostics.period': 1.25}})  # wins
    typos = write(folder, 'typo.yaml', {f'{NAMESPACE}/mpc': {typo: 0.01}})
    probe = Probe(NAMESPACE)
    proc = RosProcess('controller', NAMESPACE, log_dir=folder,
                      ros_args=[a for f in (first, second, typos) for a in ('--params-file', f)])
    try:
        texts, dumps = {}, {}
        for node in CONTROLLER_NODES:
            texts[node] = dump(probe, node)
            dumps[node] = folder / f'dump_{node}.yaml'
            dumps[node].write_text(texts[node])
        yield dict(proc=proc, files=[first, second], typo=typo, texts=texts,
                   dumps={n: str(f) for n, f in dumps.items()}, folder=folder)
    finally:
        proc.stop(signal.SIGINT)
        probe.close()


def dump(probe, node):
    """Return the YAML ``ros2 param dump`` prints for ``<namespace>/<node>``."""
    from rcl_interfaces.srv import ListParameters
    service = f'{NAMESPACE}/{node}/list_parameters'
    names = sorted(probe._call(ListParameters, service, ListParameters.Request(),
                               60.0).result.names)
    values = probe.get_parameters(node, names)
    tree = {}
    for name in names:
        insert_dict(tree, name, values[name])
    return yaml.dump({f'{NAMESPACE}/{node}': {'ros__parameters': tree}},
                     default_flow_style=False)


def dumped_values(path):
    """Return the dotted names and values of a dump file, read by the reader."""
    ((key, values),) = params.merged_sections([path])
    return key, {n: v for n, (v, _) in values.items()}


@pytest.mark.integration
def test_dump_has_the_ros2_param_dump_form(running):
    text = running['texts']['mpc']
    assert text.startswith(f'{NAMESPACE}/mpc:\n  ros__parameters:\n')
    key, values = dumped_values(running['dumps']['mpc'])
    assert key == f'{NAMESPACE}/mpc'
    assert 'use_sim_time' in values                     # ROS's own, accepted as it is
    assert set(values) - params.declared_by('mpc') <= {
        n for n in values if params.is_ros_parameter(n)}


@pytest.mark.integration
def test_a_running_node_takes_its_node_section_over_the_wildcard(running):
    _, mpc = dumped_values(running['dumps']['mpc'])
    assert mpc['mpc.solve_budget'] == 0.025


@pytest.mark.integration
def test_running_nodes_read_the_files_in_order_and_by_wildcard(running):
    values = {n: dumped_values(t)[1] for n, t in running['dumps'].items()}
    for node in params.EVALUATED_NODES:
        assert values[node]['diagnostics.period'] == 1.25, node
    assert values['guidance']['guidance.reacquire_distance'] == 12.5
    assert values['plant']['plant.seed'] == 7
    assert values['controller']['status_period'] == 2.5


@pytest.mark.integration
def test_a_typo_is_a_warn_at_node_start_naming_it_the_node_and_the_closest(running):
    typo = running['typo']
    log = running['proc'].output()     # the nodes are up: they answered the dump
    line = next((x for x in log.splitlines() if typo in x), '')
    assert '[WARN]' in line and f'{NAMESPACE}/mpc' in line, log[-3000:]
    assert "did you mean 'mpc.solve_budget'" in line
    assert running['proc'].alive()


@pytest.mark.integration
def test_every_dump_reads_back_into_the_evaluation_with_the_same_values(running):
    dumps = running['dumps']
    for node in params.EVALUATED_NODES:
        _, dumped = dumped_values(dumps[node])
        # the dump of this node over the files the nodes were started with
        values = params.load_layered(SHIPPED_FILE, *running['files'], dumps[node],
                                     namespace=NAMESPACE)
        assert {n: values[n] for n in params.declared_by(node)} == \
            {n: v for n, v in dumped.items() if not params.is_ros_parameter(n)}, node
    # each dump alone: what its node flies (names another node shares and the core does
    # not use, such as diagnostics.period, hold the first node's value)
    core = params.core_parameter_names()
    for node in params.EVALUATED_NODES:
        _, dumped = dumped_values(dumps[node])
        values = params.load_layered(SHIPPED_FILE, dumps[node], namespace=NAMESPACE)
        own = [n for n in params.declared_by(node) if n in core or n in only_declared_by(node)]
        assert own and {n: values[n] for n in own} == {n: dumped[n] for n in own}, node
    # the dumps alone (every node's, as ros2 param dump wrote them)
    alone = params.load_layered(SHIPPED_FILE, *dumps.values(), namespace=NAMESPACE)
    for node in params.EVALUATED_NODES:
        _, dumped = dumped_values(dumps[node])
        assert {n: alone[n] for n in params.declared_by(node)} == \
            {n: v for n, v in dumped.items() if not params.is_ros_parameter(n)}, node
    assert alone['mpc.solve_budget'] == 0.025 and alone['plant.seed'] == 7


@pytest.mark.integration
def test_evaluate_runs_with_the_dumps_and_flies_their_values(running):
    out = running['folder'] / 'evaluate'
    code = cli.main(['--out', str(out), '--config', *running['dumps'].values(),
                     '--namespace', NAMESPACE, '--scenarios', 'eight_paper',
                     '--controllers', 'guidance', '--quick', '--no-doa', '--duration', '1',
                     '--jobs', '1'])
    assert code == 0
    assert 'MPC budget (deadline) 25 ms' in (out / 'results.md').read_text()
    setup = sc.load_setup(list(running['dumps'].values()), namespace=NAMESPACE)
    assert setup.plant.seed == 7 and math.isclose(setup.budget, 0.025)
