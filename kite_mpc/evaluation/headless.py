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
Which ROS parameters the headless loop flies, and how (issue 39, one description of the loop).

``evaluate`` reads the same parameter files the nodes read (the one layered loader) and
builds the same core objects from them (:func:`kite_mpc.evaluation.scenarios.load_setup`).
Every parameter of the parameter table is in one of three classes here:

* **flown**: it reaches the core objects the headless loop flies (the kite, path, law,
  estimator, plant, MPC, learner, envelope): whatever a group builder of
  :mod:`kite_mpc.nodes.parameters` builds from it, the loop flies;
* **off the loop**: it does not change a command of the evaluated loop (plant, guidance
  and mpc nodes): records, diagnostics, visualisation, the stale / manual / future-stamp
  screens (headless states are never stale, late or from a pilot), and the executables
  that are not in ``evaluate``'s loop (``excite``, ``link_emulator``, ``steering_buffer``:
  measured through the nodes by ``benchmarks/link.py``);
* **refused**: it changes what the nodes send but the headless loop does not fly it (the
  node's tick timing, the plant node's publication clock, the link options of x0):
  ``evaluate`` refuses a file that sets it to anything but the shipped value, by name
  (:func:`check_flown`), instead of flying another loop than the nodes would.

Pure data and one check (no ROS): ``scripts/parameter_table.py`` writes the class into
docs/parameters.md, ``test/test_headless_parameters.py`` checks the classes against the
builders (a flown one changes the loop's setup, the others do not).
"""

FLOWN, OFF_LOOP, REFUSED = 'flown', 'off the loop', 'refused'

#: [-] name -> why it does not change a command of the evaluated loop
OFF_LOOP_REASONS = {
    'record_file': 'a record of the ticks',
    'bag_file': 'a record of the flight',
    'autostart': 'the lifecycle of the node (headless: flying from the start)',
    'external_kite': 'the plant node or a real kite (headless: the simulated plant)',
    'run_duration': 'the process\'s run time (headless: the scenario\'s duration)',
    'status_period': 'a log line',
    'executor': 'the controller process\'s executor (its timing: measured through the nodes)',
    'diagnostics.period': 'the /diagnostics period',
    'visual.path_points': 'rviz only', 'visual.trail_length': 'rviz only',
    'visual.trail_period': 'rviz only',
    'learning.save_period': 'when the profile is written to learning.file',
    'input.max_future_stamp': 'a screen of future-stamped states (headless: none)',
    'guidance.reset_gap': 'the estimator\'s reset on a gap of states (headless: none)',
    'mpc.state_timeout': 'the stale policy (headless: no state is stale)',
    'mpc.stale_hold': 'the stale policy (headless: no state is stale)',
    'mpc.stale_roll': 'the stale policy (headless: no state is stale)',
    'manual.enabled': 'the pilot\'s override (headless: no pilot)',
    'manual.timeout': 'the pilot\'s override (headless: no pilot)',
}
#: [-] groups of other executables than the evaluated loop's nodes
OFF_LOOP_GROUPS = {
    'excitation.': 'the excite executable (in place of the mpc node)',
    'link.': 'the link_emulator executable (benchmarks/link.py flies it)',
    'steering.': 'the steering_buffer executable (benchmarks/link.py flies it)',
}
#: [-] name -> what the nodes do with it that the headless loop does not
REFUSED_REASONS = {
    'mpc.trigger': 'the tick\'s phase to the guidance (headless: each tick on a fresh state)',
    'mpc.lock_margin': 'the tick\'s phase to the guidance',
    'mpc.trigger_window': 'the tick\'s wait for the guidance',
    'mpc.publish_at_deadline': 'when the command goes out within the tick',
    'mpc.compensate_age': 'x0 through the state\'s age (headless: --command-delay, '
                          '--loop-timing)',
    'mpc.link_delay': 'x0 and the plan through a link delay (headless: no link)',
    'mpc.curvature_ahead': 'the path\'s curvature along the horizon (headless: held at Q)',
    'plant.publish_rate': 'the plant node\'s state rate (headless: one state a tick)',
    'plant.real_time_factor': 'the plant node\'s clock',
    'plant.clock_step': 'the plant node\'s clock',
    'plant.wait_for_command': 'the plant node\'s wait for the first command',
}


def headless(name):
    """Return (class, how) of the parameter ``name``: FLOWN, OFF_LOOP or REFUSED."""
    if name in REFUSED_REASONS:
        return REFUSED, REFUSED_REASONS[name]
    if name in OFF_LOOP_REASONS:
        return OFF_LOOP, OFF_LOOP_REASONS[name]
    for prefix, why in OFF_LOOP_GROUPS.items():
        if name.startswith(prefix):
            return OFF_LOOP, why
    return FLOWN, 'the core objects of ' + name.split('.')[0] + '.*'


def refused(values, shipped):
    """
    Return the refused parameters ``values`` sets to another value than ``shipped``.

    ``values``, ``shipped``: dotted name -> value (the layered files, the shipped YAML).
    Each as (name, value, what the nodes do with it), sorted by name.
    """
    return [(n, values[n], REFUSED_REASONS[n]) for n in sorted(REFUSED_REASONS)
            if n in values and n in shipped and values[n] != shipped[n]]
