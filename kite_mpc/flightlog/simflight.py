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
A simulated flight written as a bag, with the timing of the ROS loop (for identification).

The plant (:func:`kite_mpc.plants.make_plant`, any fidelity) is measured every
1 / ``state_rate`` s (``kite_state`` with its noise, ``kite_state_true``); every
``control_period`` the guidance law on the newest measurement gives K_GL, the excitation
(:mod:`~kite_mpc.flightlog.excitation`) adds its offset, and the command is sent
``latency`` s after the state it answers (``roll_cmd``, logged at that time) and takes
effect in the plant from then on (``transport_delay`` s later still: a simulated command
delay for plants without an actuator dead time). The bag carries the parameter values as
the recorder writes them, so ``identify`` and ``replay`` read the tether and the path.
"""

from dataclasses import replace
import math

from kite_mpc import bag
from kite_mpc.evaluation.run_bag import EPOCH_NS   # the simulated clock of evaluate's bags too
from kite_mpc.evaluation.scenarios import cached_path, initial_state
from kite_mpc.flightlog.excitation import Excitation
from kite_mpc.guidance import GuidanceLaw
from kite_mpc.plants import make_plant

#: [s] plant integration step between events
STEP = 0.005


def simulate_flight(path_out, values, plant, duration=80.0, excitation=None, seed=0,
                    state_rate=40.0, control_period=0.05, latency=0.005,
                    transport_delay=0.0, d0=3.0, actuator=None, law_values=None):
    """
    Fly K_GL (+ excitation) on ``plant`` (PlantParams) and write the bag ``path_out``.

    ``values``: the parameter values (dotted names, e.g. from parameters.load_layered)
    for the kite, the path and the guidance law; ``excitation`` an ExcitationParams
    (None: none); ``actuator`` an :class:`~kite_mpc.flightlog.actuators.ActuatorModel`
    in place of the dynamic plant's own (None: the plant's); ``law_values`` the values
    the guidance law flies with (its kite and L0; None: ``values``). Returns the number of
    roll commands sent.
    """
    from kite_mpc.nodes import messages as names   # the JointState names (imports rclpy)
    from kite_mpc.nodes import parameters as params
    kite = params.kite_params(values)
    radius = values['kite.tether_length']
    path = cached_path(params.path_params(values), radius)
    law_values = values if law_values is None else law_values
    law = GuidanceLaw(path, params.kite_params(law_values), params.guidance_params(law_values),
                      radius)
    plant = replace(plant, tether_length=radius, seed=int(seed))
    if actuator is not None:
        from kite_mpc.flightlog.actuators import ActuatedPlant
        plant = ActuatedPlant(replace(plant, fidelity='dynamic'), kite, actuator)
    else:
        plant = make_plant(plant, kite)
    phi0, beta0, chi0 = initial_state(path, 0.0, d0, 0.0)
    plant.reset(phi=phi0, beta=beta0, heading=chi0)
    excite = Excitation(excitation) if excitation is not None else None
    stored = dict(values, **{'plant.' + k: v for k, v in plant.params.__dict__.items()})
    writer = bag.BagWriter(path_out, metadata={
        'kite_mpc_parameters': {k: repr(v) for k, v in stored.items()}})
    for topic in ('kite_state', 'kite_state_true', 'roll_cmd'):
        writer.add_topic('/' + topic, bag.TOPICS[topic])
    state_period = 1.0 / state_rate
    next_state, next_tick, pending, effect, held = 0.0, 0.0, [], [], 0.0
    latest, sent, t = None, 0, 0.0      # latest: (measurement, its GuidanceOutput)
    while t <= duration + 1e-9:
        if t >= next_state - 1e-9:
            m, true = plant.measure(), plant.true_state()
            stamp = EPOCH_NS + int(round(t * 1e9))
            writer.write('/kite_state', bag.joint_state_dict(
                stamp, names.STATE_NAMES, (m.phi, m.beta), (m.phi_dot, m.beta_dot)),
                stamp + 200_000)
            writer.write('/kite_state_true', bag.joint_state_dict(
                stamp, names.FULL_STATE_NAMES,
                (true.phi, true.beta, true.heading, true.speed, true.roll),
                (true.phi_dot, true.beta_dot) + (math.nan,) * 3), stamp + 200_000)
            # the guidance node: the law on every state; the tick takes the newest
            latest = (m, law.compute(m.phi, m.beta, m.phi_dot, m.beta_dot))
            next_state += state_period
        if t >= next_tick - 1e-9 and latest is not None:
            m, g = latest
            roll = g.roll if g.valid else 0.0
            if excite is not None and g.valid:
                roll = excite.command(t, g.roll, g.d, m.beta, kite.psi_max)
            pending.append((t + latency, roll))
            next_tick += control_period
        while pending and pending[0][0] <= t + 1e-9:
            at, roll = pending.pop(0)
            ns = EPOCH_NS + int(round(at * 1e9))
            writer.write('/roll_cmd', {'data': float(roll)}, ns, ns)
            sent += 1
            effect.append((at + transport_delay, roll))
        while effect and effect[0][0] <= t + 1e-9:
            held = effect.pop(0)[1]
        plant.advance(held, STEP)
        t += STEP
    writer.close()
    return sent
