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
Everything between the control laws and the wire: what really goes out on roll_cmd.

The mode's law (``mpc.mode``: K_GL, the MPC, or the MPC under the model monitor; or the
stale policy when the guidance is stale) proposes a roll; :class:`CommandOutput` decides
what is sent, by priority (highest first):

1. **envelope** -- the kite is outside the safety envelope (elevation below
   ``min_elevation``, angle from the wind-window centre above ``max_window_angle``, or
   ``|d|`` above ``max_distance``): an ESCAPE turn towards the escape point (towards the
   window centre and up), then a loiter circle around it; back to normal control only
   once every limit is clear by its margin (hysteresis).
2. **manual** -- a pilot's ``roll_cmd_manual`` no older than ``manual.timeout``
   (twist_mux-like: a fresh one wins, a stale one never does); non-finite or out-of-range
   values are rejected and counted.
3. **mode** -- the law's command.

Whatever wins, the command is clipped to +-psi_max and RATE LIMITED to
``kite.roll_rate_max`` from the previous command sent (actuator protection), so no
source, and no change of source (the return from manual: bumpless transfer), moves the
command faster than the actuator can follow. The laws keep running underneath (the MPC
warm-starts); the caller tells the MPC the limited command (its "last command sent").

Frames (:mod:`kite_mpc.sphere`, :mod:`kite_mpc.plant`): azimuth phi, elevation beta; the
wind-window centre is the downwind direction (phi = 0, beta = 0), at angle
``acos(cos(beta) cos(phi))`` from the kite; the heading chi is measured from local north
(towards the zenith) towards east (+phi), and a positive roll turns RIGHT (chi grows).
No ROS here: used by the mpc node and by the evaluation (kite_mpc.evaluation.scenarios).
"""

from dataclasses import dataclass, field, replace
import math
from typing import Optional

import numpy as np

from kite_mpc.local_model import accel_from_roll, wrap_angle
from kite_mpc.sphere import heading_of, local_basis, to_cartesian

#: who commanded, by priority (Output.source)
SOURCE_MODE, SOURCE_MANUAL, SOURCE_ENVELOPE = 'mode', 'manual', 'envelope'
#: reasons (the node's and the core's reasons are strings in the same column)
REASON_MANUAL, REASON_ENVELOPE = 'manual', 'envelope'
#: laws of the operator's layers (the laws' own: mpc, guidance, hold, loiter, level)
LAW_MANUAL, LAW_ESCAPE, LAW_ESCAPE_LOITER = 'manual', 'escape', 'escape_loiter'
#: the envelope's limits, as named in diagnostics (Envelope.violation)
LIMITS = ('elevation', 'window_angle', 'distance')
#: [-] relative slack of the |manual| <= psi_max check (a value printed and parsed back)
ROLL_BOUND_SLACK = 1e-9


@dataclass(frozen=True)
class ManualParams:
    """The pilot's override (``manual.*``)."""

    enabled: bool = True      # [-] false: roll_cmd_manual is ignored (and counted)
    timeout: float = 0.3      # [s] a manual command older than this no longer wins

    def __post_init__(self):
        if not self.timeout > 0.0:
            raise ValueError('manual timeout must be > 0 [s]')


@dataclass(frozen=True)
class EnvelopeParams:
    """The safety envelope and its escape (``envelope.*``)."""

    enabled: bool = True                         # [-] false: never trips
    min_elevation: float = math.radians(10.0)    # [rad] beta below this trips
    max_window_angle: float = math.radians(60.0)  # [rad] angle from the window centre
    max_distance: float = 150.0                  # [m] |d| above this trips
    margin_angle: float = math.radians(2.0)      # [rad] hysteresis of both angles
    margin_distance: float = 10.0                # [m] hysteresis of |d|
    escape_azimuth: float = 0.0                  # [rad] phi of the point the escape steers to
    escape_elevation: float = math.radians(26.0)  # [rad] its beta (the eight's centre)
    escape_heading_band: float = math.radians(20.0)  # [rad] heading error of full roll
    loiter_roll: float = math.radians(7.5)       # [rad] roll of the loiter at the point

    def __post_init__(self):
        checks = [
            (0.0 < self.min_elevation < 0.5 * math.pi, 'min_elevation must be in (0, pi/2)'),
            (0.0 < self.max_window_angle < 0.5 * math.pi,
             'max_window_angle must be in (0, pi/2)'),
            (self.max_distance > 0.0, 'max_distance must be > 0 [m]'),
            (self.margin_angle >= 0.0 and self.margin_distance >= 0.0,
             'margins must be >= 0'),
            (self.margin_distance < self.max_distance, 'margin_distance must be < max_distance'),
            (self.escape_heading_band > 0.0, 'escape_heading_band must be > 0 [rad]'),
            (self.loiter_roll > 0.0, 'loiter_roll must be > 0 [rad]'),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)
        # the escape must lead INTO the envelope: its point clear of every angle limit
        point = Pose(self.escape_azimuth, self.escape_elevation, 0.0, 0.0)
        if not self.pose_clear(point):
            raise ValueError(
                f'the escape point (azimuth {self.escape_azimuth:g}, elevation '
                f'{self.escape_elevation:g} rad) must lie inside the envelope with its margin: '
                f'elevation >= {self.min_elevation + self.margin_angle:g} rad and window '
                f'angle <= {self.max_window_angle - self.margin_angle:g} rad')

    def pose_violation(self, pose) -> str:
        """Return the first angle limit ``pose`` violates ('' if none)."""
        if pose.beta < self.min_elevation:
            return 'elevation'
        if window_angle(pose.phi, pose.beta) > self.max_window_angle:
            return 'window_angle'
        return ''

    def pose_clear(self, pose) -> bool:
        """Return True if ``pose`` is inside both angle limits by margin_angle."""
        return (pose.beta >= self.min_elevation + self.margin_angle and
                window_angle(pose.phi, pose.beta) <= self.max_window_angle - self.margin_angle)


@dataclass(frozen=True)
class OutputParams:
    """What the output stage needs: the kite's limits, the timing, the two layers."""

    psi_max: float                    # [rad] largest roll command (kite.psi_max)
    roll_rate_max: float              # [rad/s] actuator rate limit (kite.roll_rate_max)
    sample_period: float              # [s] delta: the largest step of the rate limit
    loiter_radius: float              # [m] radius of the loiter circle (escape_loiter)
    radius: float                     # [m] tether length (sphere radius)
    state_timeout: float = 0.25       # [s] a kite pose older than this is not judged
    manual: ManualParams = field(default_factory=ManualParams)
    envelope: EnvelopeParams = field(default_factory=EnvelopeParams)

    def __post_init__(self):
        if not (self.psi_max > 0.0 and self.roll_rate_max > 0.0 and self.sample_period > 0.0
                and self.radius > 0.0 and self.state_timeout > 0.0):
            raise ValueError('psi_max, roll_rate_max, sample_period, radius and '
                             'state_timeout must be > 0')
        if self.envelope.loiter_roll > self.psi_max:
            raise ValueError(f'envelope loiter_roll {self.envelope.loiter_roll!r} rad exceeds '
                             f'psi_max {self.psi_max!r}')

    @classmethod
    def make(cls, kite, radius, sample_period, state_timeout=0.25, manual=None, envelope=None):
        """Return the params of ``kite`` (KiteParams) on a tether ``radius`` [m]."""
        envelope = envelope or EnvelopeParams()
        return cls(psi_max=kite.psi_max, roll_rate_max=kite.roll_rate_max,
                   sample_period=float(sample_period),
                   loiter_radius=turn_radius(kite, envelope.loiter_roll),
                   radius=float(radius), state_timeout=float(state_timeout),
                   manual=manual or ManualParams(), envelope=envelope)


@dataclass(frozen=True)
class Pose:
    """Where the kite is and where it flies (for the envelope and the escape)."""

    phi: float       # [rad] azimuth
    beta: float      # [rad] elevation
    heading: float   # [rad] chi, from north towards east
    time: float      # [s] when it was measured (the clock of CommandOutput.decide)


@dataclass(frozen=True)
class Output:
    """What one tick sends, and why."""

    roll: float          # [rad] the command that goes out (clipped and rate limited)
    law: str             # [-] the law's name, or manual / escape / escape_loiter
    reason: str          # [-] the law's reason, or manual / envelope
    source: str          # [-] mode | manual | envelope (SOURCE_*)
    requested: float     # [rad] what the winning source asked for, before the limit
    law_roll: float      # [rad] what the mode's law proposed (it keeps running)
    limited: bool        # [-] the rate limit changed the command
    envelope: str        # [-] inside | tripped (the state after this tick) | off
    violation: str       # [-] the limit that tripped the envelope ('' when inside)


def window_angle(phi, beta):
    """Return the angle [rad] between the kite's direction and the wind-window centre."""
    k = to_cartesian(phi, beta)
    return float(np.arctan2(np.hypot(k[..., 1], k[..., 2]), k[..., 0]))


def heading_from_rates(beta, phi_dot, beta_dot):
    """Return the heading chi [rad] of a kite moving at (phi_dot, beta_dot) [rad/s]."""
    return float(heading_of(math.cos(beta) * phi_dot, beta_dot))


def bearing(phi, beta, phi_to, beta_to):
    """Return the heading [rad] of the great circle from (phi, beta) to (phi_to, beta_to)."""
    k, t = to_cartesian(phi, beta), to_cartesian(phi_to, beta_to)
    east, north, _ = local_basis(phi, beta)
    along = t - float(np.dot(t, k)) * k     # the target's direction in the tangent plane
    return float(heading_of(float(np.dot(along, east)), float(np.dot(along, north))))


def arc_angle(phi, beta, phi_to, beta_to):
    """Return the angle [rad] on the sphere between two directions."""
    k, t = to_cartesian(phi, beta), to_cartesian(phi_to, beta_to)
    return float(np.arctan2(np.linalg.norm(np.cross(k, t)), float(np.dot(k, t))))


def turn_radius(kite, roll):
    """
    Return the radius [m] of the circle flown at constant ``roll`` [rad] (eq. 1).

    v^2 / a_l with a_l = F_lift(v) sin(roll) / m: m / (1/2 rho A C_L sin(roll)), the
    same at every speed.
    """
    return 1.0 / float(accel_from_roll(roll, kite.lift_force(1.0), kite.mass, kite.psi_max))


def rate_limit(previous, command, max_step):
    """Return ``command`` moved at most ``max_step`` [rad] from ``previous`` (exact if within)."""
    if abs(command - previous) <= max_step:
        return command
    return previous + math.copysign(max_step, command - previous)


class ManualOverride:
    """The newest manual command and its counts (accepted, rejected by reason)."""

    def __init__(self):
        self.value = None        # [rad] newest accepted command
        self.received = None     # [s] when it arrived
        self.accepted = 0
        self.rejected = {'non_finite': 0, 'out_of_range': 0, 'disabled': 0}

    def offer(self, value, now, params: ManualParams, psi_max) -> Optional[str]:
        """Take a manual command [rad] arriving at ``now`` [s]; return why not, or None."""
        why = None
        if not params.enabled:
            why = 'disabled'
        elif not math.isfinite(value):
            why = 'non_finite'
        elif not abs(value) <= psi_max * (1.0 + ROLL_BOUND_SLACK):
            why = 'out_of_range'
        if why is not None:
            self.rejected[why] += 1
            return why
        self.accepted += 1
        self.value, self.received = min(psi_max, max(-psi_max, float(value))), float(now)
        return None

    def age(self, now):
        """Return the age [s] of the newest accepted command (inf if none)."""
        return math.inf if self.received is None else now - self.received

    def fresh(self, now, params: ManualParams):
        """Return the command if it wins now (enabled and no older than the timeout)."""
        if params.enabled and self.value is not None and self.age(now) <= params.timeout:
            return self.value
        return None


class Envelope:
    """The envelope's verdict with hysteresis: trips outside, clears inside by the margins."""

    def __init__(self):
        self.tripped = False
        self.violation = ''
        self.trips = 0
        self.since = None      # [s] time of the trip

    def update(self, pose, d, now, params: OutputParams) -> bool:
        """
        Judge the newest ``pose`` (None or older than state_timeout: not judged) and ``d`` [m].

        Return True if the envelope tripped at this call. With no fresh pose the angle
        limits keep their verdict: a tripped envelope stays tripped.
        """
        env = params.envelope
        if not env.enabled:
            self.tripped, self.violation = False, ''
            return False
        fresh = pose is not None and now - pose.time <= params.state_timeout
        known_d = d is not None and math.isfinite(d)
        violation = env.pose_violation(pose) if fresh else ''
        if not violation and known_d and abs(d) > env.max_distance:
            violation = 'distance'
        if not self.tripped:
            if violation:
                self.tripped, self.violation, self.since = True, violation, now
                self.trips += 1
                return True
            return False
        clear = fresh and env.pose_clear(pose) and (
            not known_d or abs(d) <= env.max_distance - env.margin_distance)
        if clear:
            self.tripped, self.violation = False, ''
        elif violation:
            self.violation = violation
        return False


def escape_command(pose, previous, params: OutputParams):
    """
    Return (roll [rad], law) of the escape from ``pose`` (None: not known).

    Steer along the great circle to the escape point (towards the window centre and up):
    full roll while the heading error exceeds escape_heading_band, proportional within
    it (positive error: the point is to the right, positive roll). Within one loiter
    circle's diameter of the point, or without a known pose, loiter at loiter_roll in
    the direction of ``previous`` [rad] (the command sent last).
    """
    env = params.envelope
    if pose is not None:
        far = arc_angle(pose.phi, pose.beta, env.escape_azimuth, env.escape_elevation)
        if far * params.radius > 2.0 * params.loiter_radius:
            error = float(wrap_angle(bearing(pose.phi, pose.beta, env.escape_azimuth,
                                             env.escape_elevation) - pose.heading))
            share = min(1.0, max(-1.0, error / env.escape_heading_band))
            return params.psi_max * share, LAW_ESCAPE
    return math.copysign(env.loiter_roll, previous if previous != 0.0 else 1.0), \
        LAW_ESCAPE_LOITER


class CommandOutput:
    """
    The output stage: envelope > manual > mode, then the rate limit; one decide() per tick.

    ``previous`` is the last command sent (0 before the first: the actuator assumed
    neutral); every output is at most ``roll_rate_max * min(dt, sample_period)`` from it.
    """

    def __init__(self, params: OutputParams):
        self.params = params
        self.manual = ManualOverride()
        self.envelope = Envelope()
        self.pose: Optional[Pose] = None
        self.previous = 0.0          # [rad] last command sent
        self.previous_time = None    # [s] when
        self.counts = {SOURCE_MODE: 0, SOURCE_MANUAL: 0, SOURCE_ENVELOPE: 0}
        self.limited = 0             # ticks whose command the rate limit changed

    def configure(self, params: OutputParams):
        """Use new parameters from the next decision on (the state is kept)."""
        self.params = params

    def offer_manual(self, value, now):
        """Take a roll_cmd_manual value [rad] received at ``now`` [s]; return why not, or None."""
        return self.manual.offer(value, now, self.params.manual, self.params.psi_max)

    def observe(self, pose: Pose):
        """Take the newest kite pose."""
        self.pose = pose

    def decide(self, roll, law, reason, now, d=None) -> Output:
        """Return what goes out at ``now`` [s] when the mode's law proposes ``roll`` [rad]."""
        p = self.params
        law_roll = float(roll)
        self.envelope.update(self.pose, d, now, p)
        manual = self.manual.fresh(now, p.manual)
        if self.envelope.tripped:
            fresh = self.pose is not None and now - self.pose.time <= p.state_timeout
            requested, law = escape_command(self.pose if fresh else None, self.previous, p)
            source, reason = SOURCE_ENVELOPE, REASON_ENVELOPE
        elif manual is not None:
            requested, law, source, reason = manual, LAW_MANUAL, SOURCE_MANUAL, REASON_MANUAL
        else:
            requested, source = law_roll, SOURCE_MODE
        if not math.isfinite(requested):    # never sent: the last command is held
            requested = self.previous
        requested = min(p.psi_max, max(-p.psi_max, requested))
        dt = p.sample_period
        if self.previous_time is not None and 0.0 <= now - self.previous_time < dt:
            dt = now - self.previous_time
        out = rate_limit(self.previous, requested, p.roll_rate_max * dt)
        limited = out != requested
        self.previous, self.previous_time = out, now
        self.counts[source] += 1
        self.limited += limited
        return Output(roll=out, law=law, reason=reason, source=source, requested=requested,
                      law_roll=law_roll, limited=limited,
                      envelope=('off' if not p.envelope.enabled else
                                'tripped' if self.envelope.tripped else 'inside'),
                      violation=self.envelope.violation)

    def apply(self, decision, pose, d, now, sent=None):
        """
        Return ``decision`` (a dataclass with roll, law, reason) as it goes out at ``now``.

        The evaluation's one call per tick: ``pose`` the kite's :class:`Pose`, ``d`` [m]
        (None: unknown); ``sent(roll, overridden)``, if given, tells the MPC the command
        sent and whether another source than the mode's law commanded.
        """
        self.observe(pose)
        out = self.decide(decision.roll, decision.law, decision.reason, now, d)
        if sent is not None:
            sent(out.roll, out.source != SOURCE_MODE)
        return replace(decision, roll=out.roll, law=out.law, reason=out.reason)

    def reset(self, roll=0.0):
        """Start again from ``roll`` [rad] as the last command sent (a new run)."""
        self.previous, self.previous_time = float(roll), None
