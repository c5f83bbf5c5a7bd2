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
The simulated kites of every fidelity, built by one function: :func:`make_plant`.

``plant.fidelity`` 'paper' and 'realistic' are the kinematic :class:`kite_mpc.plant.KitePlant`,
'dynamic' the point mass driven by forces, :class:`kite_mpc.dynamic_plant.DynamicPlant`.
Both plants stand below this module and know nothing of each other's construction.
"""

from kite_mpc.dynamic_plant import DynamicPlant
from kite_mpc.plant import KitePlant, PlantParams


def make_plant(params: PlantParams, kite):
    """
    Return the plant of ``params.fidelity``: KitePlant ('paper', 'realistic') or DynamicPlant.

    Both have reset(phi, beta, heading, roll), advance(roll_command, duration), measure(),
    true_state() (KiteMeasurement), time, at_edge, params, state and ``noisy``.
    """
    if params.fidelity == 'dynamic':
        return DynamicPlant(params, kite)
    return KitePlant(params, kite)
