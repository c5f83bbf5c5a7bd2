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
package.xml declares a rosdep key for every third-party module the code imports.

So that ``rosdep install --from-paths src --ignore-src -y`` gives a ROS user all of it.
Every import of kite_mpc/ and launch/ needs an exec_depend; of test/ and benchmarks/ an
exec_depend or a test_depend. A module missing from ROSDEP_KEY fails the test: adding an
import means choosing its key.
"""

import ast
from pathlib import Path
import sys

from catkin_pkg.package import parse_package

ROOT = Path(__file__).resolve().parents[1]

#: imported top-level module -> its rosdep key (rosdistro's rosdep/*.yaml, ROS packages)
ROSDEP_KEY = {
    'rclpy': 'rclpy', 'rcl_interfaces': 'rcl_interfaces',
    'builtin_interfaces': 'builtin_interfaces', 'std_msgs': 'std_msgs', 'std_srvs': 'std_srvs',
    'sensor_msgs': 'sensor_msgs', 'geometry_msgs': 'geometry_msgs', 'nav_msgs': 'nav_msgs',
    'diagnostic_msgs': 'diagnostic_msgs', 'rosgraph_msgs': 'rosgraph_msgs',
    'lifecycle_msgs': 'lifecycle_msgs', 'trajectory_msgs': 'trajectory_msgs',
    'ament_index_python': 'ament_index_python',
    'launch': 'launch', 'launch_ros': 'launch_ros',
    'numpy': 'python3-numpy', 'yaml': 'python3-yaml', 'matplotlib': 'python3-matplotlib',
    'casadi': 'casadi-pip',
    'dask': 'python3-dask', 'distributed': 'python3-distributed', 'tqdm': 'python3-tqdm',
    'mcap': 'python3-mcap-pip', 'mcap_ros2': 'python3-mcap-ros2-support-pip',
    'rosbags': 'python3-rosbags-pip',
    'pytest': 'python3-pytest', 'hypothesis': 'python3-hypothesis',
    'catkin_pkg': 'python3-catkin-pkg', 'ament_copyright': 'ament_copyright',
    'ament_flake8': 'ament_flake8', 'ament_pep257': 'ament_pep257',
}


def _first_party():
    """Return the names the code imports from this repository itself."""
    names = {'kite_mpc'}
    for folder in ('test', 'benchmarks'):
        names |= {p.stem for p in (ROOT / folder).glob('*.py')}
    return names


def imported(folders):
    """Return {top-level module: first file importing it} of the .py files in ``folders``."""
    found = {}
    for folder in folders:
        for path in sorted((ROOT / folder).rglob('*.py')):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    found.setdefault(name.split('.')[0], path.relative_to(ROOT))
    skip = set(sys.stdlib_module_names) | _first_party()
    return {m: p for m, p in found.items() if m not in skip}


def _declared():
    pkg = parse_package(str(ROOT / 'package.xml'))
    return {d.name for d in pkg.exec_depends}, {d.name for d in pkg.test_depends}


def test_every_run_time_import_has_an_exec_depend():
    run, _ = _declared()
    modules = imported(['kite_mpc', 'launch'])
    assert {'casadi', 'numpy', 'rclpy', 'yaml', 'launch', 'launch_ros'} <= set(modules)
    for module, where in modules.items():
        assert module in ROSDEP_KEY, f'{module} ({where}): add its rosdep key to ROSDEP_KEY'
        assert ROSDEP_KEY[module] in run, \
            f'{where} imports {module}: package.xml needs <exec_depend>{ROSDEP_KEY[module]}'


def test_every_test_import_has_a_declared_key():
    run, test = _declared()
    modules = imported(['test', 'benchmarks'])
    assert {'pytest', 'hypothesis', 'catkin_pkg'} <= set(modules)
    for module, where in modules.items():
        assert module in ROSDEP_KEY, f'{module} ({where}): add its rosdep key to ROSDEP_KEY'
        assert ROSDEP_KEY[module] in run | test, \
            f'{where} imports {module}: package.xml needs <test_depend>{ROSDEP_KEY[module]}'


def test_the_pytest_plugins_the_suite_relies_on_are_declared():
    # loaded by pytest, never imported by name: conftest marks tests flaky (rerunfailures),
    # scripts/test.sh runs the suite on two workers (xdist)
    _, test = _declared()
    assert {'python3-pytest-rerunfailures', 'python3-pytest-xdist'} <= test
