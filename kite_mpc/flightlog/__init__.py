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
Flight logs: from a bag (or the per-tick CSV) to a report, a fitted kite model, a replay.

ROS-free (numpy, the mcap libraries): :mod:`~kite_mpc.flightlog.log` reads a flight,
:mod:`~kite_mpc.flightlog.report` (``report``), :mod:`~kite_mpc.flightlog.identify`
(``identify``), :mod:`~kite_mpc.flightlog.replay` (``replay``) and
:mod:`~kite_mpc.flightlog.excitation` (the roll manoeuvre, and the ``excite`` node).
"""
