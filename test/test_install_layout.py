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


"""The installed layout is what `ros2 run` and `ros2 launch` resolve in a Jazzy install."""

from importlib import metadata
import os
from pathlib import Path

from ament_index_python.packages import get_package_prefix, get_package_share_directory
from catkin_pkg.package import parse_package
import pytest

PACKAGE = 'kite_mpc'
ROOT = Path(__file__).resolve().parents[1]


def _console_scripts():
    eps = metadata.distribution(PACKAGE).entry_points
    return sorted(ep.name for ep in eps if ep.group == 'console_scripts')


def test_package_is_in_the_ament_index():
    prefix = Path(get_package_prefix(PACKAGE))
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file()


def test_console_scripts_are_declared():
    assert {'plant', 'guidance', 'mpc', 'controller'} <= set(_console_scripts())


@pytest.mark.parametrize('name', _console_scripts())
def test_executable_is_where_ros2_run_looks(name):
    # ros2 run resolves <prefix>/lib/<package>/<executable>
    path = Path(get_package_prefix(PACKAGE)) / 'lib' / PACKAGE / name
    assert path.is_file(), f'{path} missing'
    assert os.access(path, os.X_OK), f'{path} not executable'


@pytest.mark.parametrize('relative', [
    'package.xml',
    'config/kite_mpc.yaml',
    'launch/kite_mpc.launch.py',
])
def test_share_holds_package_data(relative):
    assert (Path(get_package_share_directory(PACKAGE)) / relative).is_file()


@pytest.mark.parametrize('folder, pattern', [
    ('config', '*.yaml'), ('config/paths', '*.csv'), ('launch', '*.launch.py')])
def test_every_data_file_is_installed(folder, pattern):
    share = Path(get_package_share_directory(PACKAGE)) / folder
    sources = list((ROOT / folder).glob(pattern))
    assert sources, f'no {pattern} in {folder}'
    for source in sources:
        assert (share / source.name).is_file(), f'{source.name} not installed'


def test_package_xml_is_an_ament_python_package():
    pkg = parse_package(str(ROOT / 'package.xml'))
    assert pkg.name == PACKAGE
    assert pkg.package_format == 3
    assert pkg.get_build_type() == 'ament_python'
    assert 'Apache-2.0' in pkg.licenses
    exec_deps = {d.name for d in pkg.exec_depends}
    assert {'rclpy', 'std_msgs', 'sensor_msgs', 'geometry_msgs', 'nav_msgs',
            'diagnostic_msgs', 'python3-numpy'} <= exec_deps


def test_the_suite_runs_against_a_plain_install_not_the_sources():
    """scripts/env.sh builds with a plain `colcon build`, as a user or a release does."""
    import kite_mpc
    installed = Path(kite_mpc.__file__).resolve().parent
    assert ROOT / 'kite_mpc' != installed and (ROOT / 'kite_mpc') not in installed.parents, \
        f'kite_mpc is imported from the sources ({installed}), not from an install space'
    assert not (installed / 'handoff.py').is_symlink()


def test_every_file_the_package_reads_at_run_time_is_installed():
    import kite_mpc
    installed = Path(kite_mpc.__file__).resolve().parent
    data = [p for p in (ROOT / 'kite_mpc').rglob('*')
            if p.is_file() and p.suffix not in ('.py', '.pyc') and '__pycache__' not in p.parts]
    assert data, 'the package reads handoff.cpp at run time'
    for source in data:
        target = installed / source.relative_to(ROOT / 'kite_mpc')
        assert target.is_file(), f'{source.name} is not installed ({target})'
        assert target.read_bytes() == source.read_bytes(), f'{target} is stale: rebuild'
