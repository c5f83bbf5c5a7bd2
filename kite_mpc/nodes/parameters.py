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

Parameter files are read here for everyone exactly as ``--ros-args --params-file`` reads
them (``/**``, node and namespaced sections, wildcards, several files in order; see
docs/parameter-files.md): the evaluation and the benchmarks through
:func:`read_parameter_files`, which refuses a name no kite_mpc node declares; a node
logs a WARN for such a name (:func:`warn_unknown_overrides`, called by :func:`declare`).
"""

from dataclasses import dataclass, fields
import difflib
import math
import os
import re
from typing import Dict, Iterable, List, Mapping, Sequence, Tuple

# the range table; its names are re-exported (params.SPECS, params.MPC_NODE, ...)
from kite_mpc.nodes.parameter_table import (  # noqa: F401
    CONTROLLER_NODE, EXCITE_NODE, GUIDANCE_NODE, KITE, LINK_NODE, LIVE, MPC_NODE, PLANT_NODE,
    REBUILD, STEERING_NODE,
    select, Spec, SPEC_BY_NAME, SPECS, START)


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
    """
    Return the ``/**`` section of a parameter file, with dotted names (the shipped form).

    Read by the one reader (:func:`read_sections`); what a NODE gets from a file (its own
    sections too) is :func:`node_overrides`, what the evaluation flies is
    :func:`read_parameter_files`.
    """
    values: Dict[str, object] = {}
    for section in read_sections(path):
        if section.key == '/**':
            values.update(section.values)
    return values


# -- parameter files, read as ``--ros-args --params-file`` reads them --------------------
#
# rcl parses every --params-file in order into one table of node-name sections: a node
# name seen again (in the same or a later file) updates its section in place, a new one
# is appended. rclpy (rclpy/src/rclpy/node.cpp, _populate_node_parameters_from_rcl_params)
# then applies, IN THAT ORDER, every section whose name matches the node's fully
# qualified name: the name gets a leading '/', '/*' stands for one namespace level and
# '/**' for any number, the match is over the whole name. A later section overrides an
# earlier one name by name. As runtime.with_default_params loads the shipped YAML (its
# '/**') first, '/**' comes first and node sections (``/mpc:``) always override it.

#: the kite_mpc nodes: node name (as each node class passes it to rclpy's Node) -> what
#: it declares (the selectors of the parameter table).
NODES: Dict[str, Tuple[str, ...]] = {
    'plant': PLANT_NODE, 'guidance': GUIDANCE_NODE, 'mpc': MPC_NODE,
    'controller': CONTROLLER_NODE, 'excite': EXCITE_NODE,
    'link_emulator': LINK_NODE, 'steering_buffer': STEERING_NODE,
    'bag_recorder': tuple(SPEC_BY_NAME)}   # the recorder keeps every value in the bag
#: the nodes the headless evaluation and the benchmarks stand in for.
EVALUATED_NODES = ('plant', 'guidance', 'mpc')


class ParameterFileError(ValueError):
    """A parameter file (or a section of it) that cannot be used as given."""


@dataclass(frozen=True)
class Section:
    """One node-name section of a parameter file."""

    path: str                       # [-] the file
    key: str                        # [-] the node name as written ('/**', 'mpc', '/*/mpc')
    values: Mapping[str, object]    # [-] dotted parameter name -> value


def read_sections(path: str) -> List[Section]:
    """
    Return the node-name sections of the parameter file ``path``, in file order.

    Each section is flattened by rclpy's own reader
    (``rclpy.parameter.parameter_dict_from_yaml_file``: nested keys joined with dots,
    values typed as ROS types them). Raises ParameterFileError for a file that is no
    ROS parameter file.
    """
    import yaml
    from rclpy.parameter import parameter_dict_from_yaml_file, parameter_value_to_python
    try:
        with open(path) as handle:
            doc = yaml.safe_load(handle)
    except yaml.YAMLError as exc:
        raise ParameterFileError(f'{path}: not valid YAML: {exc}') from exc
    if doc is None:
        return []
    if not isinstance(doc, dict):
        raise ParameterFileError(f'{path}: not a ROS parameter file (expected node names '
                                 "such as '/**:' or '/mpc:' at the top)")
    sections = []
    for key, body in doc.items():
        if not (isinstance(body, dict) and isinstance(body.get('ros__parameters'), dict)):
            raise ParameterFileError(
                f"{path}: section '{key}' has no ros__parameters mapping (write each node "
                "section as '/**:', '/mpc:' or '/kite1/mpc:' with ros__parameters under "
                'it; nested namespace keys are not read here)')
        try:
            msgs = parameter_dict_from_yaml_file(path, target_nodes=[key])
        except RuntimeError as exc:
            raise ParameterFileError(f'{path}: {exc}') from exc
        sections.append(Section(path, str(key), {
            name: parameter_value_to_python(msg.value) for name, msg in msgs.items()}))
    return sections


def merged_sections(paths: Sequence[str]) -> List[Tuple[str, Dict[str, tuple]]]:
    """
    Return rcl's table of the files ``paths`` (given in this order): (node name, section).

    One entry per node name in the order it first appears; a later file's section of
    the same name updates it. Each section maps a parameter to (value, file).
    """
    table: Dict[str, Dict[str, tuple]] = {}
    for path in paths:
        for section in read_sections(path):
            entry = table.setdefault(section.key, {})
            entry.update({n: (v, section.path) for n, v in section.values.items()})
    return list(table.items())


def node_fqn(name: str, namespace: str = '') -> str:
    """Return the fully qualified name of node ``name`` in ``namespace`` ('/kite1/mpc')."""
    ns = namespace.strip('/')
    return f'/{ns}/{name}' if ns else f'/{name}'


def section_matches(key: str, fqn: str) -> bool:
    """Return True if the section ``key`` applies to the node ``fqn`` (as rclpy decides)."""
    pattern = key if key.startswith('/') else '/' + key
    try:
        return re.fullmatch(pattern.replace('/*', r'(/\w+)'), fqn) is not None
    except re.error:
        return False


def node_overrides(paths: Sequence[str], fqn: str, table=None) -> Dict[str, tuple]:
    """
    Return what the node ``fqn`` gets from the files ``paths``: name -> (value, source).

    ``source`` says the section and the file; ``table`` is :func:`merged_sections` of
    ``paths`` if already read.
    """
    got: Dict[str, tuple] = {}
    for key, section in (merged_sections(paths) if table is None else table):
        if section_matches(key, fqn):
            got.update({n: (v, f"section '{key}' of {path}")
                        for n, (v, path) in section.items()})
    return got


def ros_parameter_names() -> Tuple[Tuple[str, ...], Tuple[str, ...]]:
    """Return (names, prefixes) of ROS's own parameters of an rclpy node (not kite_mpc's)."""
    from rclpy.time_source import USE_SIM_TIME_NAME
    from rclpy.type_description_service import START_TYPE_DESCRIPTION_SERVICE_PARAM
    # qos_overrides.<topic>.<entity>.<policy>: rclpy/qos_overriding_options.py
    return (USE_SIM_TIME_NAME, START_TYPE_DESCRIPTION_SERVICE_PARAM), ('qos_overrides.',)


def is_ros_parameter(name: str) -> bool:
    """Return True for ROS's own parameters (use_sim_time, ...), which every node may have."""
    names, prefixes = ros_parameter_names()
    return name in names or name.startswith(prefixes)


def declared_by(node: str) -> frozenset:
    """Return the names the kite_mpc node ``node`` declares."""
    return frozenset(s.name for s in select(NODES[node]))


def closest(word: str, candidates: Iterable[str]) -> str:
    """Return ' (did you mean ...?)' with the closest of ``candidates``, or ''."""
    match = difflib.get_close_matches(word, list(candidates), n=1)
    return f" (did you mean '{match[0]}'?)" if match else ''


def unknown_name_reason(name: str) -> str:
    """Return why ``name`` is refused: no kite_mpc node declares it, and the closest name."""
    return ('no kite_mpc node declares it' + closest(name, SPEC_BY_NAME)
            + ' (the names: docs/parameters.md)')


def check_sections(paths: Sequence[str], namespace: str = '') -> None:
    """
    Raise unless every section of ``paths`` is for a kite_mpc node and holds its names.

    A section must apply to at least one kite_mpc node (in ``namespace``); each name in
    it must be declared by one of the nodes it applies to (or be ROS's own, such as
    use_sim_time, which ``ros2 param dump`` writes), with the declared type and in range.
    """
    fqns = {node: node_fqn(node, namespace) for node in NODES}
    for path in paths:
        for section in read_sections(path):
            nodes = [n for n, fqn in fqns.items() if section_matches(section.key, fqn)]
            where = f"section '{section.key}' of {path}"
            if not nodes:
                raise ParameterFileError(f'{where} applies to none of the kite_mpc nodes '
                                         f"{', '.join(fqns.values())}"
                                         + _section_hint(section.key))
            known = frozenset().union(*(declared_by(n) for n in nodes))
            for name, value in section.values.items():
                if is_ros_parameter(name):
                    continue
                if name not in SPEC_BY_NAME:
                    raise ParameterError(name, f'in {where}: {unknown_name_reason(name)}')
                if name not in known:
                    owners = [n for n in NODES if name in declared_by(n)]
                    raise ParameterError(name, f"in {where}: not declared by the "
                                               f"{', '.join(nodes)} node (declared by "
                                               f"{', '.join(owners)})")
                check_type(SPEC_BY_NAME[name], value, where)


def _section_hint(key: str) -> str:
    """Return a hint for a section that applies to no kite_mpc node."""
    head, _, last = key.rstrip('/').rpartition('/')
    if last in NODES and head.strip('/') and '*' not in head:
        return f' (it is for a node in namespace {head}: give --namespace {head})'
    match = difflib.get_close_matches(last, list(NODES), n=1)
    return f" (did you mean '{head}/{match[0]}'?)" if match else ''


def check_type(spec: Spec, value, where: str = '') -> None:
    """Raise ParameterError unless ``value`` has exactly the spec's type (as rclpy wants)."""
    if type(value) is not spec.kind:
        raise ParameterError(spec.name, f'{"in " + where + ": " if where else ""}expected '
                                        f'{spec.kind.__name__}, got {value!r}'
                                        + (' (write floats with a decimal point)'
                                           if spec.kind is float else ''))
    check_value(spec, value)


def read_parameter_files(paths: Sequence[str], namespace: str = '',
                         nodes: Sequence[str] = EVALUATED_NODES) -> Dict[str, object]:
    """
    Return the values the kite_mpc ``nodes`` get from ``paths`` (as --params-file, in order).

    Each node takes what applies to it (:func:`node_overrides`, node sections over
    ``/**``) and keeps the names it declares; the result holds each name once (the first
    of ``nodes`` that declares it), so a name that two of these nodes declare and the
    core is built from (:func:`core_parameter_names`: kite, path, L0, ...) must reach
    both with one value: the evaluation runs one kite on one path. Raises ParameterError
    / ParameterFileError for a name no kite_mpc node declares (with the closest known
    name), a section for no kite_mpc node, a wrong type, a value out of range, two nodes
    given different values of a core parameter.
    """
    check_sections(paths, namespace)
    table = merged_sections(paths)
    core = core_parameter_names()
    values: Dict[str, object] = {}
    origin: Dict[str, tuple] = {}
    for node in nodes:
        declared = declared_by(node)
        for name, (value, source) in node_overrides(paths, node_fqn(node, namespace),
                                                    table).items():
            if name not in declared:
                continue
            if name in values and values[name] != value and name in core:
                first, where = origin[name]
                raise ParameterError(
                    name, f'the {first} node gets {values[name]!r} ({where}), the {node} '
                          f'node {value!r} ({source}): the evaluation and the benchmarks '
                          'stand in for both with one value; set it alike for every node '
                          "(in /** or in each node's section, e.g. pass the dumps of all "
                          'the nodes)')
            values.setdefault(name, value)
            origin.setdefault(name, (node, source))
    check_values(values)
    return values


def load_layered(base: str, *overlays: str, namespace: str = '') -> Dict[str, object]:
    """
    Return what the evaluated nodes get from the YAML ``base`` and then ``overlays``.

    As the executables read ``--params-file`` over the shipped kite_mpc.yaml: a partial
    overlay such as config/realistic_kite.yaml changes only what it names
    (:func:`read_parameter_files`; empty names are skipped).
    """
    return read_parameter_files([p for p in (base, *overlays) if p], namespace)


def warn_unknown_overrides(node) -> List[str]:
    """
    Log a WARN for every override of ``node`` that no kite_mpc node declares; return them.

    The overrides are what rcl resolved for this node from every --params-file and -p
    (rclpy keeps them in ``Node._parameter_overrides``; Jazzy has no public accessor);
    rclpy itself ignores a name nobody declares, so a typo would pass silently.
    """
    unknown = sorted(n for n in getattr(node, '_parameter_overrides', {})
                     if n not in SPEC_BY_NAME and not is_ros_parameter(n))
    for name in unknown:
        node.get_logger().warn(
            f"parameter '{name}' given to node {node.get_fully_qualified_name()} is ignored: "
            + unknown_name_reason(name))
    return unknown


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

#: the core dataclasses the builders below fill: class -> (module, parameter group).
CORE = {
    'KiteParams': ('kite_mpc.local_model', 'kite.'),
    'PathParams': ('kite_mpc.path', 'path.'),
    'GuidanceParams': ('kite_mpc.guidance', 'guidance.'),
    'EstimatorParams': ('kite_mpc.estimator', 'estimator.'),
    'PlantParams': ('kite_mpc.plant', 'plant.'),
    'MpcParams': ('kite_mpc.mpc', 'mpc.'),
}


def core_class(name: str):
    """Return the core dataclass ``name`` (a key of CORE); imported on first use."""
    import importlib
    return getattr(importlib.import_module(CORE[name][0]), name)


def _build_core(name: str, values: Mapping[str, object]):
    """Construct the core dataclass ``name`` from its parameters."""
    return _build(core_class(name), values, CORE[name][1], RENAMES.get(name))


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


def kite_params(values):
    """Return the core KiteParams from the kite.* parameters."""
    return _build_core('KiteParams', values)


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
    """Return the core MpcParams from the mpc.* parameters and guidance.saturation."""
    return _build_core('MpcParams', values)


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
