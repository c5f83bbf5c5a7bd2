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
Start plant, guidance and mpc as three processes with config/kite_mpc.yaml.

ros2 launch kite_mpc kite_mpc.launch.py [params_file:=...] [namespace:=...]
    [external_kite:=true]   # no simulated kite (plant); the mpc node (a lifecycle node)
                            # waits unconfigured: ros2 lifecycle set /mpc configure, activate
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import UnlessCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def generate_launch_description():
    default_params = os.path.join(
        get_package_share_directory('kite_mpc'), 'config', 'kite_mpc.yaml')
    params_file = LaunchConfiguration('params_file')
    namespace = LaunchConfiguration('namespace')
    external_kite = LaunchConfiguration('external_kite')

    def node(executable, parameters=(), **kwargs):
        return Node(package='kite_mpc', executable=executable, name=executable,
                    namespace=namespace, parameters=[params_file, *parameters],
                    output='screen', emulate_tty=True, **kwargs)
    # a real kite is armed explicitly: the mpc node activates itself on the simulated one only
    simulated = PythonExpression(["'", external_kite, "'.lower() != 'true'"])

    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='YAML with the parameters of all kite_mpc nodes'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace for all nodes and their topics'),
        DeclareLaunchArgument('external_kite', default_value='false',
                              description='true: control a real/external kite, no plant node'),
        node('plant', condition=UnlessCondition(external_kite)),
        node('guidance'),
        node('mpc', parameters=[{'autostart': simulated}]),
    ])
