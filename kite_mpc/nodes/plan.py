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
``roll_plan``: the roll commands the mpc node commits to over the horizon, every tick.

trajectory_msgs/msg/JointTrajectory, one joint ``roll`` [rad]: the standard message for
"these set-points at these times", which rviz / Foxglove plot and a steering unit can
read without kite_mpc. ``header.stamp`` = the stamp of the kite state the tick answered;
point k has ``positions = [roll_k]`` and ``time_from_start`` = (tick time - that stamp)
+ mpc.link_delay + k h (h = mpc.horizon / mpc.intervals), so the first point is the
roll_cmd of the tick, due when it reaches the kite (the MPC planned it so: x0 is
propagated over mpc.link_delay too). The rolls are those of the rollout that went out: the
MPC's controls, or on a fallback the guidance law's own rollout (u = 0), each
interval's a_s + u turned into a roll (eq. 1: psi = arcsin((a_s + u) / abar sin
psi_max)). When no rollout flies (manual or envelope command) the plan is that command
held for one interval (two equal points). A stale tick (no new state) sends no plan:
the kite plays the newest one to its bounds, then the ground's plain roll_cmd (its
stale policy) or its own safe roll (kite_mpc.steering).
"""

import math

from builtin_interfaces.msg import Duration
import numpy as np
from sensor_msgs.msg import TimeReference
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from kite_mpc.command_output import SOURCE_MODE
from kite_mpc.link import LinkEstimate
from kite_mpc.nodes import messages as msgs
from kite_mpc.steering import check_plan, Plan

#: the mpc node's reason of a stale tick (mpc_node.REASON_STALE; no import circle)
REASON_STALE = 'stale'

JOINT = 'roll'
#: the kite side's report of each plan's arrival (steering_buffer -> the mpc node)
ACK_TOPIC = 'roll_plan_ack'


def plan_rolls(tick, psi_max, step, lead=0.0):
    """
    Return (offsets [s] after the state stamp, rolls [rad]) of the plan of ``tick``.

    None on a stale tick (no new state: the plan on the kite stays the newest one).
    ``lead`` [s]: the plan starts this long after the tick (mpc.link_delay).
    """
    first = tick.tick_time - tick.sample.stamp_ns * 1e-9 + lead
    r, o = tick.result, tick.output
    ratio = getattr(r, 'accel_ratio', None)
    if tick.reason == REASON_STALE and (o is None or o.source == SOURCE_MODE):
        return None
    if ratio is None or (o is not None and o.source != SOURCE_MODE) or \
            tick.law not in ('mpc', 'guidance'):
        return [first, first + step], [tick.roll, tick.roll]
    s = math.sin(psi_max)
    rolls = [tick.roll] + [math.asin(min(1.0, max(-1.0, float(q))) * s) for q in ratio[1:]]
    return [first + k * step for k in range(len(rolls))], rolls


def curvature_ahead(path, s_q, speed, step, intervals, at_q, speed_ahead=None, lead=0.0):
    """
    Return the N curvatures [1/m] of the path where the kite starts each shooting interval.

    Flown along the path from Q (arc length ``s_q`` [m]) at ``speed`` [m/s] (or each
    interval's ``speed_ahead``), ``step`` [s] per interval; the first is ``at_q``, the
    guidance law's own curvature at Q (so that u = 0 at x0 stays exactly its K_GL).
    With the curvature at Q held instead, the plan's later points miss every change of
    the figure-of-eight's turn (1 s of open-loop playback: 1.6 m off, 0.18 m with this).
    ``lead`` [s] > 0: x0 is that far ahead of the state (its age, mpc.link_delay, the
    dead time), so the profile starts ``speed lead`` [m] past Q, the first too: where the
    kite is when u_0 acts (at Q, 50 ms each way: 0.17 m RMS d, 0.035 m so; lossless 0.03).
    """
    speeds = (np.full(intervals, float(speed)) if speed_ahead is None
              else np.asarray(speed_ahead, dtype=float).reshape(intervals))
    lead = max(0.0, float(lead))
    s = s_q + speeds[0] * lead + np.concatenate(([0.0], np.cumsum(speeds[:-1] * step)))
    kappa = np.array(path.curvature(np.mod(s, path.length)), dtype=float).reshape(intervals)
    if not lead > 0.0:
        kappa[0] = at_q
    return kappa


def guidance_at_x0(result, psi_max, otherwise):
    """
    Return the fallback's roll [rad]: K_GL where x0 is, its rollout's first command.

    With the link options x0 lies the state's age, mpc.link_delay and the dead time
    after the state; the guidance node's K_GL (``otherwise``, [rad]) answers the state.
    """
    ratio = getattr(result, 'accel_ratio', None)
    if ratio is None or len(ratio) == 0 or not math.isfinite(float(ratio[0])):
        return otherwise
    return math.asin(min(1.0, max(-1.0, float(ratio[0]))) * math.sin(psi_max))


def plan_message(stamp_ns, offsets, rolls):
    """Return the JointTrajectory of a plan (stamp [ns], offsets [s], rolls [rad])."""
    msg = JointTrajectory()
    msg.header.stamp = msgs.ns_to_stamp(stamp_ns)
    msg.joint_names = [JOINT]
    for t, roll in zip(offsets, rolls):
        ns = int(round(t * 1e9))
        msg.points.append(JointTrajectoryPoint(
            positions=[float(roll)], time_from_start=Duration(sec=ns // 10 ** 9,
                                                              nanosec=ns % 10 ** 9)))
    return msg


def parse_plan(msg, psi_max) -> Plan:
    """Return the checked Plan of a roll_plan message; raise msgs.Rejected if unusable."""
    if list(msg.joint_names) != [JOINT] or any(len(p.positions) != 1 for p in msg.points):
        raise msgs.Rejected('misnamed', f'joint_names {list(msg.joint_names)!r}: want '
                                        f'[{JOINT!r}] with one position per point')
    offsets = [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points]
    try:
        return check_plan(msgs.stamp_to_ns(msg.header.stamp) * 1e-9, offsets,
                          [p.positions[0] for p in msg.points], psi_max)
    except ValueError as exc:
        raise msgs.Rejected(str(exc), f'roll plan of {len(offsets)} points refused') from exc


def plan_key(msg):
    """Return a roll_plan's key [ns]: its stamp + its first point's time (its tick's)."""
    d = msg.points[0].time_from_start if msg.points else Duration()
    return msgs.stamp_to_ns(msg.header.stamp) + d.sec * 10 ** 9 + d.nanosec


def ack_message(msg, arrival_ns):
    """
    Return the roll_plan_ack of plan ``msg`` that arrived at ``arrival_ns`` (the kite's clock).

    sensor_msgs/TimeReference: ``header.stamp`` = the arrival, ``time_ref`` = the plan's
    key (:func:`plan_key`), ``source`` = 'roll_plan'.
    """
    ack = TimeReference()
    ack.header.stamp = msgs.ns_to_stamp(arrival_ns)
    ack.time_ref = msgs.ns_to_stamp(plan_key(msg))
    ack.source = 'roll_plan'
    return ack


def splice_plan(new: Plan, now: float, current: float, rate: float, step: float,
                psi_max: float) -> Plan:
    """
    Return ``new`` spliced onto the command ``current`` [rad] that went out at ``now`` [s].

    A newer plan answers a newer state, so its command for ``now`` differs from the one
    flying (after a loss or an outage, by much): played as it is, the difference is a step
    that reaches the actuator at its full rate limit. Spliced, the plan carries that
    difference as an offset that decays linearly at ``rate`` [rad/s] from the time it
    takes over (``now``, or its first point if that is later): the command is the plan's
    own plus the offset, on a grid of ``step`` [s] (the buffer's tick) merged with the
    plan's points, so the splice adds at most ``rate`` to the plan's own roll rate (one
    grid step of offset, ``rate step``, per step) and the plan flies unchanged
    |offset| / ``rate`` s later. The decay ends at the plan's last-but-one point at the
    latest (a plan is never played that far: steering.max_age). The first point keeps its
    time (the plan's order among plans) and the last two theirs (its end); the rolls are
    clipped to +-``psi_max``. A plan of one point, one that is over, or no difference:
    ``new`` itself.
    """
    o = new.offsets
    offset = current - new.at(now)
    start = max(now - new.stamp, o[0])
    if len(o) < 2 or not (rate > 0.0 and step > 0.0 and math.isfinite(offset)) \
            or abs(offset) < 1e-9 or start >= o[-2]:
        return new
    limit = min(start + abs(offset) / rate, o[-2])

    def rolled(t):
        left = max(0.0, abs(offset) - rate * max(0.0, t - start))
        roll = new.at(new.stamp + t) + math.copysign(left, offset)
        return min(psi_max, max(-psi_max, roll))
    grid = {start + k * step for k in range(int((limit - start) / step) + 1)} | {limit}
    grid |= {t for t in o if start < t < limit}
    times, rolls = [o[0]], [rolled(start)]
    for t in sorted(grid):
        if t > times[-1] + 1e-9:
            times.append(t)
            rolls.append(rolled(t))
    for t, roll in zip(o, new.rolls):
        if t > times[-1] + 1e-9:
            times.append(t)
            rolls.append(roll)
    return Plan(new.stamp, tuple(times), tuple(rolls))


class PlanPublisher:
    """
    The mpc node's roll_plan publisher, and what the link does to it (:attr:`link`).

    Each plan sent is remembered by its key; the kite side's ``roll_plan_ack`` of it
    gives the downlink's delay (kite_mpc.link.LinkEstimate, which the node also feeds
    the states' ages).
    """

    def __init__(self, node, values, callback_group=None):
        self._values = values
        self._clock = node.get_clock()
        self.link = LinkEstimate()
        self._pub = node.create_publisher(JointTrajectory, 'roll_plan', msgs.CONTROL_QOS)
        node.create_subscription(TimeReference, ACK_TOPIC, self._on_ack,
                                 msgs.EXTERNAL_HISTORY_QOS, callback_group=callback_group)

    def _on_ack(self, msg):
        now = self._clock.now().nanoseconds * 1e-9
        self.link.ack(msgs.stamp_to_ns(msg.time_ref), msgs.stamp_to_ns(msg.header.stamp) * 1e-9,
                      now)

    def downlink(self):
        """Return the downlink delay [s] to plan for: mpc.link_delay (>= 0), else measured."""
        fixed = self._values['mpc.link_delay']
        return float(fixed) if fixed >= 0.0 else self.link.downlink()

    def curvature(self, controller, path, sample, speed_ahead=None, state_age=None):
        """
        Return the curvature the step predicts with: ahead (mpc.curvature_ahead) or at Q.

        ``state_age`` [s] (the step's, when mpc.compensate_age or mpc.link_delay is on):
        x0 lies that and the dead time after the state, and so does the path it starts on;
        None: at Q (the state's own, the shipped loop).
        """
        lead = 0.0 if state_age is None else (min(1.0, max(0.0, state_age))
                                              + controller.model.dead_time)
        ahead = self._values['mpc.curvature_ahead']
        if not (ahead or lead > 0.0) or path is None:
            return sample.curvature
        try:
            kappa = curvature_ahead(path, sample.s_q, sample.speed, controller.ocp.step,
                                    controller.intervals, sample.curvature, speed_ahead,
                                    lead)
        except (ArithmeticError, ValueError):
            return sample.curvature
        if not ahead:     # the curvature at Q held, from where x0 is
            kappa = float(kappa[0])
        return kappa if np.all(np.isfinite(kappa)) else sample.curvature

    def publish(self, tick, step, lead=None):
        """
        Publish the plan of ``tick`` (``step`` [s]: the OCP's interval h), if heard.

        ``lead`` [s]: the downlink delay the tick planned for (None: :meth:`downlink`).
        """
        if self._pub.get_subscription_count() == 0:
            return        # nobody plays it (0.4 ms a tick saved on the timer's thread)
        plan = plan_rolls(tick, self._values['kite.psi_max'], step,
                          self.downlink() if lead is None else lead)
        if plan is not None:
            msg = plan_message(tick.sample.stamp_ns, *plan)
            self._pub.publish(msg)
            self.link.sent(plan_key(msg), self._clock.now().nanoseconds * 1e-9)
