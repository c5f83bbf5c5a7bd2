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

"""Install kite_mpc with the layout ros2 run / ros2 launch expect."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'kite_mpc'

# One executable per node, plus the closed loop and the tools.
EXECUTABLES = {
    'plant': 'kite_mpc.nodes.plant_node:main',
    'guidance': 'kite_mpc.nodes.guidance_node:main',
    'mpc': 'kite_mpc.nodes.mpc_node:main',
    'controller': 'kite_mpc.nodes.controller:main',
    'evaluate': 'kite_mpc.evaluation.cli:main',
    'recorder': 'kite_mpc.nodes.bag_recorder:main',
    'report': 'kite_mpc.flightlog.report:main',
    'identify': 'kite_mpc.flightlog.identify:main',
    'learn': 'kite_mpc.flightlog.learn:main',
    'replay': 'kite_mpc.flightlog.replay:main',
    'excite': 'kite_mpc.flightlog.excite_node:main',
    'link_emulator': 'kite_mpc.nodes.link_emulator:main',
    'steering_buffer': 'kite_mpc.nodes.steering_buffer:main',
}

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    # every file the package reads at run time: the native hand-off's C++ source is
    # compiled at the first start (kite_mpc.handoff), so it ships with the modules
    package_data={PACKAGE: ['handoff.cpp']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE + '/config/paths', glob('config/paths/*.csv')),
        ('share/' + PACKAGE + '/config/campaigns', glob('config/campaigns/*.yaml')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='kite_mpc developers',
    maintainer_email='kite_mpc@example.org',
    description='Guidance law + MPC path following for airborne wind energy kites.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [f'{name} = {target}' for name, target in EXECUTABLES.items()],
    },
)
