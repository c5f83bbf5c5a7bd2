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
Conversion between the core's values and the ROS messages, in one place.

Topics (all names relative, so namespaces and remaps work):

=============== ============================= ===================================
topic           type                          content
=============== ============================= ===================================
kite_state      sensor_msgs/JointState        name [azimuth, elevation], position
                                              [phi, beta] rad, velocity
                                              [phi_dot, beta_dot] rad/s, stamp =
                                              measurement time
kite_state_true sensor_msgs/JointState        name FULL_STATE_NAMES (kite_state's plus
                                              heading, speed, roll), position [phi,
                                              beta, chi, v, psi] rad, rad, rad, m/s, rad,
                                              velocity [phi_dot, beta_dot, nan x 3],
                                              effort empty: the simulated true state
kite_state_     sensor_msgs/JointState        the same names and units: the estimate the
estimate                                      guidance law used, effort = standard
                                              deviation of each position (the filter's)
guidance        sensor_msgs/JointState        name GUIDANCE_NAMES, position = values
                                              (m, rad, m/s^2, -, N, m, 1/m), stamp =
                                              the stamp of the state they come from;
                                              then a_bias [m/s^2] (the estimator's
                                              lateral acceleration bias, NaN: none),
                                              optional for readers
roll_cmd        std_msgs/Float64              roll command psi [rad], + turns right
reference_path  nav_msgs/Path                 frame ``ground``, transient local
kite_trail      nav_msgs/Path                 frame ``ground``, bounded length
=============== ============================= ===================================

Frame ``ground``: origin at the ground station, x downwind, y crosswind to the left
looking downwind, z up; the kite is at r (cos b cos p, cos b sin p, sin b).

JointState is parsed by NAME, never by index; a message that is wrong-length,
mis-named, duplicated in its names, non-finite, out of order, repeated or stamped in
the future raises :class:`Rejected` with a short reason code (for the diagnostic
counters) and a readable detail (for the log line).
"""

from dataclasses import dataclass
import math
from typing import Optional, Sequence

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

FRAME = 'ground'
STATE_NAMES = ('azimuth', 'elevation')
#: kite_state_true and kite_state_estimate: kite_state's names first, so kite_state readers
#: can read them too
FULL_STATE_NAMES = STATE_NAMES + ('heading', 'speed', 'roll')
GUIDANCE_NAMES = ('d', 'eta', 'eta2', 'L1', 'a_s', 'eta_bar', 'region', 'K_GL', 'speed',
                  'lift', 's_q', 'curvature')
#: unit of each guidance value, for the README and `ros2 topic echo` readers.
GUIDANCE_UNITS = {'d': 'm', 'eta': 'rad', 'eta2': 'rad', 'L1': 'm', 'a_s': 'm/s^2',
                  'eta_bar': 'rad', 'region': '-', 'K_GL': 'rad', 'speed': 'm/s',
                  'lift': 'N', 's_q': 'm', 'curvature': '1/m'}
#: guidance values a reader takes when present and does without when not (publishers
#: from before they existed): name -> unit. ``a_bias`` [m/s^2]: the EKF's lateral
#: acceleration bias (> 0 turns right, issue 23 item 2), NaN when the estimator is off or
#: has no bias state; it reaches MpcController.step as ``accel_bias``.
GUIDANCE_OPTIONAL_UNITS = {'a_bias': 'm/s^2'}

#: kite_state, guidance, roll_cmd publishers: reliable, volatile, keep last 10.
CONTROL_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
#: what the nodes subscribe with: reliable, keep last 1, so a node that falls behind
#: always works on the NEWEST state / guidance / command, never on a backlog.
INPUT_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
#: what the nodes subscribe to data from OTHER people's nodes with (kite_state from a
#: kite driver, roll_cmd in the plant): best effort, keep last 1. A best-effort
#: subscription matches reliable publishers (ours) and best-effort ones (a driver using
#: qos_profile_sensor_data) alike; a reliable one would get nothing from the latter.
#: Only the newest sample matters to a controller, so a lost one is simply replaced.
EXTERNAL_INPUT_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                                durability=DurabilityPolicy.VOLATILE,
                                history=HistoryPolicy.KEEP_LAST)
#: the same, keep last 10: the mpc node's record matches states to ticks by stamp
EXTERNAL_HISTORY_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                                  durability=DurabilityPolicy.VOLATILE,
                                  history=HistoryPolicy.KEEP_LAST)
#: reference_path: reliable, transient local (late subscribers such as rviz get it).
LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         history=HistoryPolicy.KEEP_LAST)
#: kite_trail: reliable, volatile, keep last 1 (each message holds the whole trail).
TRAIL_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
#: /diagnostics: reliable, volatile, keep last 10 (what diagnostic_aggregator uses).
DIAGNOSTICS_QOS = CONTROL_QOS


class Rejected(ValueError):
    """An input message that must not be used: ``code`` for counters, text for the log."""

    def __init__(self, code: str, detail: str):
        super().__init__(f'{code}: {detail}')
        self.code = code
        self.detail = detail


@dataclass(frozen=True)
class KiteStateSample:
    """One kite_state message, checked."""

    stamp_ns: int     # [ns] measurement time (ROS clock)
    phi: float        # [rad] azimuth
    beta: float       # [rad] elevation
    phi_dot: float    # [rad/s]
    beta_dot: float   # [rad/s]


@dataclass(frozen=True)
class GuidanceSample:
    """One guidance message, checked (the GuidanceOutput of a valid state)."""

    stamp_ns: int     # [ns] stamp of the kite state it came from
    d: float          # [m] cross-track distance, + left of the direction of travel
    eta: float        # [rad] angle from L1 to the velocity
    eta2: float       # [rad] heading error to the path tangent
    L1: float         # [m] sqrt(d^2 + L0^2)
    a_s: float        # [m/s^2] guidance lateral acceleration (eq. 11)
    eta_bar: float    # [rad] saturation angle (eq. 4)
    region: int       # [-] 1, 2 or 3 (eqs. 4-6)
    K_GL: float       # [rad] guidance roll command (eq. 7)
    speed: float      # [m/s] kite speed used
    lift: float       # [N] lift force used
    s_q: float        # [m] arc length of the projection Q on the path
    curvature: float  # [1/m] geodesic curvature of the path at Q, > 0 turning left
    a_bias: Optional[float] = None   # [m/s^2] estimator's lateral acceleration bias (> 0
    #                                  turns right); None: none (NaN or not in the message)


def stamp_to_ns(stamp: Time) -> int:
    """Return a builtin_interfaces/Time as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Return integer nanoseconds as a builtin_interfaces/Time."""
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


def _by_name(msg: JointState, names: Sequence[str], with_velocity: bool):
    """Return {name: (position, velocity)} of a JointState, checked, or raise Rejected."""
    got = list(msg.name)
    if len(set(got)) != len(got):
        raise Rejected('misnamed', f'duplicate joint names {got}')
    missing = [n for n in names if n not in got]
    if missing:
        raise Rejected('misnamed', f'names {got} lack {missing}')
    if len(msg.position) != len(got):
        raise Rejected('wrong_length', f'{len(got)} names but {len(msg.position)} positions')
    if with_velocity and len(msg.velocity) != len(got):
        raise Rejected('wrong_length', f'{len(got)} names but {len(msg.velocity)} velocities')
    index = {n: i for i, n in enumerate(got)}
    out = {}
    for n in names:
        pos = float(msg.position[index[n]])
        vel = float(msg.velocity[index[n]]) if with_velocity else 0.0
        if not (math.isfinite(pos) and math.isfinite(vel)):
            raise Rejected('non_finite', f'{n} = {pos!r} / rate {vel!r}')
        out[n] = (pos, vel)
    return out


def kite_state_message(stamp_ns: int, phi: float, beta: float, phi_dot: float,
                       beta_dot: float) -> JointState:
    """Return the kite_state JointState of a measurement."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = FRAME
    msg.name = list(STATE_NAMES)
    msg.position = [float(phi), float(beta)]
    msg.velocity = [float(phi_dot), float(beta_dot)]
    return msg


def parse_kite_state(msg: JointState) -> KiteStateSample:
    """Return the checked content of a kite_state message or raise Rejected."""
    v = _by_name(msg, STATE_NAMES, with_velocity=True)
    return KiteStateSample(stamp_ns=stamp_to_ns(msg.header.stamp),
                           phi=v['azimuth'][0], beta=v['elevation'][0],
                           phi_dot=v['azimuth'][1], beta_dot=v['elevation'][1])


@dataclass(frozen=True)
class FullStateSample:
    """One kite_state_true / kite_state_estimate message, checked."""

    stamp_ns: int     # [ns] measurement time (ROS clock)
    phi: float        # [rad] azimuth
    beta: float       # [rad] elevation
    phi_dot: float    # [rad/s]
    beta_dot: float   # [rad/s]
    heading: float    # [rad] chi, from local north towards east
    speed: float      # [m/s]
    roll: float       # [rad] actual roll psi
    std: tuple        # standard deviations of (phi, beta, chi, v, psi), () if none


def full_state_message(stamp_ns: int, m, std=None) -> JointState:
    """Return the JointState of a KiteMeasurement ``m`` (``std``: 5 standard deviations)."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = FRAME
    msg.name = list(FULL_STATE_NAMES)
    msg.position = [float(m.phi), float(m.beta), float(m.heading), float(m.speed),
                    float(m.roll)]
    msg.velocity = [float(m.phi_dot), float(m.beta_dot)] + [math.nan] * 3
    if std is not None:
        msg.effort = [float(x) for x in std]
    return msg


def parse_full_state(msg: JointState) -> FullStateSample:
    """Return the checked content of a kite_state_true / _estimate message or raise Rejected."""
    v = _by_name(msg, STATE_NAMES, with_velocity=True)
    w = {k: p for k, (p, _) in _by_name(msg, FULL_STATE_NAMES[2:], with_velocity=False).items()}
    std = ()
    if len(msg.effort):
        if len(msg.effort) != len(msg.name):
            raise Rejected('wrong_length', f'{len(msg.name)} names but {len(msg.effort)} '
                                           'efforts')
        index = {n: i for i, n in enumerate(msg.name)}
        std = tuple(float(msg.effort[index[n]]) for n in FULL_STATE_NAMES)
    return FullStateSample(stamp_ns=stamp_to_ns(msg.header.stamp), phi=v['azimuth'][0],
                           beta=v['elevation'][0], phi_dot=v['azimuth'][1],
                           beta_dot=v['elevation'][1], heading=w['heading'],
                           speed=w['speed'], roll=w['roll'], std=std)


def guidance_message(stamp_ns: int, out, a_bias: Optional[float] = None) -> JointState:
    """
    Return the guidance JointState of a core GuidanceOutput (stamp of its state).

    ``a_bias`` [m/s^2]: the estimator's lateral acceleration bias, appended as the value
    ``a_bias`` (NaN: the estimator has none); None: the message has only GUIDANCE_NAMES.
    """
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = FRAME
    msg.name = list(GUIDANCE_NAMES)
    msg.position = [float(out.d), float(out.eta), float(out.eta2), float(out.L1),
                    float(out.a_s), float(out.eta_bar), float(out.region), float(out.roll),
                    float(out.speed), float(out.lift), float(out.s_q),
                    float(out.curvature)]
    if a_bias is not None:
        msg.name.append('a_bias')
        msg.position.append(float(a_bias))
    return msg


def _accel_bias(msg: JointState) -> Optional[float]:
    """
    Return the a_bias [m/s^2] of a guidance message (lengths already checked), or None.

    Missing (a publisher from before it) or NaN (no bias state): None, no bias; +-inf is a
    broken publisher and rejected like any other non-finite value.
    """
    names = list(msg.name)
    if 'a_bias' not in names:
        return None
    value = float(msg.position[names.index('a_bias')])
    if math.isnan(value):
        return None
    if not math.isfinite(value):
        raise Rejected('non_finite', f'a_bias = {value!r}')
    return value


def parse_guidance(msg: JointState) -> GuidanceSample:
    """Return the checked content of a guidance message or raise Rejected."""
    v = {k: p for k, (p, _) in _by_name(msg, GUIDANCE_NAMES, with_velocity=False).items()}
    a_bias = _accel_bias(msg)
    region = v['region']
    if region not in (1.0, 2.0, 3.0):
        raise Rejected('bad_value', f'region {region!r} is not 1, 2 or 3')
    if v['speed'] <= 0.0 or v['lift'] <= 0.0 or v['L1'] <= 0.0:
        raise Rejected('bad_value', f"speed {v['speed']!r}, lift {v['lift']!r}, "
                                    f"L1 {v['L1']!r} must be > 0")
    return GuidanceSample(stamp_ns=stamp_to_ns(msg.header.stamp), d=v['d'], eta=v['eta'],
                          eta2=v['eta2'], L1=v['L1'], a_s=v['a_s'], eta_bar=v['eta_bar'],
                          region=int(region), K_GL=v['K_GL'], speed=v['speed'],
                          lift=v['lift'], s_q=v['s_q'], curvature=v['curvature'],
                          a_bias=a_bias)


class StampGate:
    """Reject stamps that go back in time, repeat, or lie in the future."""

    def __init__(self):
        self.last_ns: Optional[int] = None   # [ns] stamp of the last accepted message

    def check(self, stamp_ns: int, now_ns: int, max_future_ns: int) -> None:
        """Accept ``stamp_ns`` (remember it) or raise Rejected."""
        if stamp_ns > now_ns + max_future_ns:
            raise Rejected('future_stamp',
                           f'stamped {(stamp_ns - now_ns) * 1e-9:.3f} s in the future')
        if self.last_ns is not None:
            if stamp_ns == self.last_ns:
                raise Rejected('duplicate', 'same stamp as the previous message')
            if stamp_ns < self.last_ns:
                raise Rejected('out_of_order', f'{(self.last_ns - stamp_ns) * 1e-9:.3f} s '
                                               'older than the previous message')
        self.last_ns = stamp_ns

    def reset(self) -> None:
        """Forget the last stamp (after a restart of the source)."""
        self.last_ns = None


def roll_message(roll: float) -> Float64:
    """Return the roll_cmd message of a roll angle [rad]."""
    return Float64(data=float(roll))


def parse_roll(msg: Float64) -> float:
    """Return the roll command [rad] of a roll_cmd message or raise Rejected."""
    value = float(msg.data)
    if not math.isfinite(value):
        raise Rejected('non_finite', f'roll_cmd {value!r}')
    return value


def sphere_to_ground(phi: float, beta: float, radius: float):
    """Return the position (x, y, z) [m] in frame ``ground`` of (phi, beta) on the sphere."""
    cb = math.cos(beta)
    return radius * cb * math.cos(phi), radius * cb * math.sin(phi), radius * math.sin(beta)


def pose(phi: float, beta: float, radius: float, stamp: Time) -> PoseStamped:
    """Return a PoseStamped (identity orientation) at (phi, beta) in frame ``ground``."""
    p = PoseStamped()
    p.header.stamp = stamp
    p.header.frame_id = FRAME
    p.pose.position.x, p.pose.position.y, p.pose.position.z = sphere_to_ground(phi, beta,
                                                                               radius)
    p.pose.orientation.w = 1.0
    return p


def path_message(phis: Sequence[float], betas: Sequence[float], radius: float,
                 stamp: Time) -> Path:
    """Return a nav_msgs/Path through the points (phi, beta) on the sphere of ``radius``."""
    msg = Path()
    msg.header.stamp = stamp
    msg.header.frame_id = FRAME
    msg.poses = [pose(float(p), float(b), radius, stamp) for p, b in zip(phis, betas)]
    return msg
