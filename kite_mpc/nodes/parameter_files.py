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
Parameter files, read for everyone exactly as ``--ros-args --params-file`` reads them.

``/**``, node and namespaced sections, wildcards, several files in order (see
docs/parameter-files.md): the evaluation and the benchmarks read them through
:func:`read_parameter_files`, which refuses a name no kite_mpc node declares; a node
logs a WARN for such a name (:func:`warn_unknown_overrides`, called by
:func:`kite_mpc.nodes.parameters.declare`).  rclpy is imported only inside the functions
that need it.
"""

from dataclasses import dataclass
import difflib
import os
import re
from typing import Dict, Iterable, List, Mapping, Sequence, Tuple

from kite_mpc.nodes.parameter_checks import (check_type, check_values, core_parameter_names,
                                             ParameterError)
from kite_mpc.nodes.parameter_table import (CONTROLLER_NODE, EXCITE_NODE, GUIDANCE_NODE,
                                            LINK_NODE, MPC_NODE, PLANT_NODE, select,
                                            SPEC_BY_NAME, STEERING_NODE)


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


def resolve_data_file(name: str) -> str:
    """Return ``name`` as given if it exists, else the file of that name in share config."""
    if not name or os.path.isabs(name) or os.path.exists(name):
        return name
    try:
        candidate = os.path.join(os.path.dirname(default_params_file()), name)
    except Exception:  # package not installed: leave the name for the error message
        return name
    return candidate if os.path.exists(candidate) else name
