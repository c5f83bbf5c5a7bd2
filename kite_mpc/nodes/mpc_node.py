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
``mpc``: the MPC on a timer of period delta = ``mpc.sample_period``; one roll_cmd per tick.

A lifecycle node (commands only while active). Each tick takes the newest ``guidance``:
fresh, it runs the core ``MpcController.step`` within ``mpc.solve_budget`` and sends its
answer (the MPC's, or K_GL on a fallback or by ``mpc.mode``); stale, the stale policy
(hold, then loiter: ``stale_policy``). What goes out is the output stage's decision
(``Operating``: envelope > roll_cmd_manual > the mode's law, rate limited to
kite.roll_rate_max; kite_mpc.command_output). The command goes out at tick + budget
(``mpc.publish_at_deadline``, from a thread of its own) or as soon as the step returned.
Composed of small pieces: ``DecisionOutputs`` (mpc_prediction, mpc_decision),
``TickRecorder`` (record_file), ``TickStats`` and ``DeadlinePublisher`` (tick_stats),
``TickTrigger`` (the timer, mpc.trigger locked / guidance), ``Operating`` (operating),
``fault_injection`` (tests only). Parameter changes are validated on set and applied
after (a rebuild of the OCP runs on a thread and is swapped in, or reverted).
Details: docs/design.md, "The nodes at run time".
"""

from dataclasses import fields
import math
import threading
import time
from typing import Optional

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from kite_mpc import speed_profile, workers
from kite_mpc.nodes import diagnostics as diag
from kite_mpc.nodes import fault_injection as faults
from kite_mpc.nodes.decision import DecisionOutputs
from kite_mpc.nodes.learning import NodeLearning
from kite_mpc.nodes import messages as msgs
from kite_mpc.nodes import parameters as params
from kite_mpc.nodes.operating import Operating
from kite_mpc.nodes.plan import guidance_at_x0, PlanPublisher
from kite_mpc.nodes import recorder, runtime
from kite_mpc.nodes.stale_policy import is_stale, stale_command
from kite_mpc.nodes.tick_stats import DeadlinePublisher, Tick, TickStats
from kite_mpc.nodes.tick_trigger import TickTrigger

#: columns of the per-tick CSV (record_file)
RECORD_COLUMNS = recorder.COLUMNS

#: node-side reason, in addition to the core's FallbackReason values.
REASON_STALE = 'stale'       # the newest guidance is older than mpc.state_timeout
#: [s] a step returning later than this after its deadline counts as a tick overrun.
OVERRUN_TOLERANCE = 1e-3
#: [-] relative slack of the |K_GL| <= kite.psi_max check of guidance messages.
ROLL_BOUND_SLACK = 1e-9


def _ocp_parameter_names():
    from kite_mpc.mpc import LIVE_FIELDS, MpcParams
    return {'mpc.' + f.name for f in fields(MpcParams) if f.name not in LIVE_FIELDS}


def _live_mpc_names():
    from kite_mpc.mpc import LIVE_FIELDS
    from kite_mpc.residual import LIVE_FIELDS as LEARNING
    return {'mpc.' + f for f in LIVE_FIELDS} | {'learning.' + f for f in LEARNING}
    # MpcController.retune: no rebuild


class MpcNode(LifecycleNode):
    """
    Publish one roll command per sampling period: MPC, guidance fallback, or stale policy.

    A managed (lifecycle) node: the solver is built on ``configure`` and roll_cmd goes out
    only while ACTIVE; ``deactivate`` stops the commands at once. With ``autostart``
    (``autostart`` parameter, unless the constructor says otherwise) it configures and
    activates itself at start, and a solver that cannot be built stops it (exit code 2).
    """

    def __init__(self, autostart=None, **kwargs):
        super().__init__('mpc', **kwargs)
        self._values = params.declare(self, params.MPC_NODE)
        self._fault_mode = faults.fault_injection_mode()
        self._tick_fault = faults.tick_fault()
        self._settings = params.mpc_node_settings(self._values)
        self._input = params.input_settings(self._values)
        params.mpc_params(self._values)        # invalid values stop the node now (exit 2)
        params.kite_params(self._values)
        self._lock = threading.Lock()
        self._controller = None                # built on configure
        self._lifecycle = 'unconfigured'
        self._active = False                   # roll_cmd goes out only while active
        self._inactive_ticks = 0
        self._rebuild_names = _ocp_parameter_names() | set(params.KITE) | {'guidance.lookahead'} \
            | {s.name for s in params.select(('learning.',)) if s.change == 'rebuild'}
        self._path_names = {'kite.tether_length'} | {
            s.name for s in params.select(('path.',))}
        self._needs_reset = False
        self._latest: Optional[msgs.GuidanceSample] = None
        self._received = (None, 0)             # (stamp, ROS time [ns]) of its arrival
        self._gate = msgs.StampGate()
        self._health = diag.InputHealth(self.get_logger(), 'guidance')
        self._t0_ns = self.get_clock().now().nanoseconds
        self._stale_since = None
        # totals since start
        self._ticks = 0
        self._idle_ticks = 0                  # ticks before the first guidance
        self._stats = TickStats()             # counts since start, /diagnostics windows
        self._rebuilds = 0
        self._rebuild_failures = 0
        self._building = False                # a rebuild thread is running
        #: a rebuild's Python runs between the ticks only (kite_mpc.workers.OffTickGate)
        self._rebuild_gate = workers.OffTickGate(self._settings.sample_period)
        self._reverting = False               # set_parameters of a failed rebuild's revert
        self._last_tick_ns = None
        self._last_tick: Optional[Tick] = None
        self._listeners = []

        tick_group = MutuallyExclusiveCallbackGroup()   # the timer keeps time on its own
        input_group = MutuallyExclusiveCallbackGroup()
        self._pub = self.create_publisher(Float64, 'roll_cmd', msgs.CONTROL_QOS)
        self._outputs = DecisionOutputs(self, self._values)   # mpc_prediction, mpc_decision
        self._learning = NodeLearning(self, self._values,     # the residual learner's side
                                      lambda: self._controller)
        # roll_plan (kite_mpc.nodes.plan) and what the link does (its acks, the states' ages)
        self._plan = PlanPublisher(self, self._values, input_group)
        self._down = 0.0                      # [s] the downlink delay the last tick planned for
        self._clock_warned = False
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                               msgs.DIAGNOSTICS_QOS)
        self._record = None                   # TickRecorder of record_file
        if self._settings.record_file:
            self._open_record(self._settings.record_file)
        # the envelope's pose (and the record's phi, beta); created before the guidance
        # subscription: taken first when both are ready
        self.create_subscription(JointState, 'kite_state', self._on_state,
                                 msgs.EXTERNAL_HISTORY_QOS, callback_group=input_group)
        # roll_cmd_manual, the envelope, the rate limit: what goes out (command_output)
        self._operating = Operating(self, self._values, input_group)
        self.create_subscription(JointState, 'guidance', self._on_guidance, msgs.INPUT_QOS,
                                 callback_group=input_group)
        self._deadline = DeadlinePublisher(self._send, self.get_logger())
        self._trigger = TickTrigger(self, self._settings, self._on_tick, lambda: self._active,
                                    tick_group)         # timer, phase lock, watchdog
        self.create_timer(self._values['diagnostics.period'], self._on_diagnostics)
        self._pending_rebuild = None          # (values, changed, previous) of an accepted set
        self.add_on_set_parameters_callback(params.on_set_callback(self._values, self._apply))
        self.add_post_set_parameters_callback(self._after_set)
        if self._fault_mode:
            self.get_logger().error(
                f'FAULT INJECTION ACTIVE ({faults.FAULT_INJECTION_ENV}={self._fault_mode}): '
                'the solver is broken on purpose; never fly like this')
        if self._tick_fault is not None:
            self.get_logger().error(
                f'FAULT INJECTION ACTIVE ({faults.TICK_FAULT_ENV}={self._tick_fault.label}): '
                'ticks are skipped or delayed on purpose; never fly like this')
        s = self._settings
        self.get_logger().info(
            f"MPC every {s.sample_period * 1e3:.0f} ms (budget {s.solve_budget * 1e3:.1f} ms, "
            f"solver {self._values['mpc.solver']}) -> {self.resolve_topic_name('roll_cmd')}")
        autostart = self._values['autostart'] if autostart is None else autostart
        self._prebuilt = None
        if autostart:   # build now so that a solver that cannot be built stops the node
            self._prebuilt = self._make_controller(self._values)
            self.trigger_configure()
            self.trigger_activate()
        else:
            self.get_logger().info(
                f'unconfigured: no roll_cmd until `ros2 lifecycle set '
                f'{self.get_fully_qualified_name()} configure` and then `activate`')

    # -- lifecycle (managed node) -----------------------------------------------------------
    def on_configure(self, state):
        """Build the MPC (the solver); FAILURE with the reason logged if it cannot be."""
        prebuilt, self._prebuilt = self._prebuilt, None
        try:
            controller = prebuilt or self._make_controller(self._values)
        except params.ParameterError as exc:
            self.get_logger().error(f'configure failed: {exc}')
            return TransitionCallbackReturn.FAILURE
        with self._lock:
            self._controller = controller
        self._needs_reset = True
        self._lifecycle = 'inactive'
        self.get_logger().info('configured (inactive): the MPC is built, no roll_cmd yet')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        """Start commanding: one roll_cmd per tick from the next tick on."""
        self._needs_reset = True               # no warm start from before the pause
        self._active = True
        self._lifecycle = 'active'
        self.get_logger().info(f"active: commanding {self.resolve_topic_name('roll_cmd')}")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state):
        """Stop commanding at once (the tick under way publishes nothing)."""
        self._active = False
        self._lifecycle = 'inactive'
        self.get_logger().warning('deactivated: no roll_cmd is sent until activated again')
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state):
        """Drop the MPC (back to unconfigured)."""
        self._active = False
        with self._lock:
            controller, self._controller = self._controller, None
        if controller is not None:
            controller.close()
        self._lifecycle = 'unconfigured'
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        """Stop commanding (the process ends the node)."""
        self._active = False
        self._lifecycle = 'finalized'
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state):
        """Stop commanding after an error in a transition."""
        self._active = False
        self._lifecycle = 'unconfigured'
        return TransitionCallbackReturn.SUCCESS

    # -- construction / parameters ---------------------------------------------------------
    def _make_controller(self, values, rebuild=False):
        from kite_mpc.mpc import MpcController
        if rebuild:
            faults.check_rebuild(self._fault_mode)
        mode = self._fault_mode if self._fault_mode in faults.SOLVER_FAULTS else ''
        injector = faults.FaultySolver(mode) if mode else None
        try:
            # off the ticks' way (GIL and CPU) on a run-time rebuild; the first build (no
            # ticks yet, nothing waits) times its C calls for the later ones
            with self._rebuild_gate.paced():
                controller = MpcController(
                    params.mpc_params(values), params.kite_params(values),
                    lookahead=values['guidance.lookahead'],
                    sample_period=values['mpc.sample_period'], solve_fn=injector)
        except params.ParameterError:
            raise
        except (ValueError, TypeError, RuntimeError) as exc:
            raise params.ParameterError('mpc', f'cannot build the MPC: {exc}') from exc
        if injector is not None:
            injector.solve = controller.ocp.solve
        controller.monitor.logger = self.get_logger()   # its trip WARN and return INFO
        self._learning.attach(controller)               # the saved profile (learning.file)
        for item in controller.degraded:   # an accelerator that is not ready: say so, once
            self.get_logger().warning(
                f'{item.parameter} is true but cannot be used ({item.reason}); running the '
                f'portable path instead (set {item.parameter} false to choose it)')
        return controller

    def _apply(self, values, changed):
        settings = params.mpc_node_settings(values)
        if self._path_names.intersection(changed):
            self._outputs.configure(values)    # the prediction's path; refused if invalid
        if self._rebuild_names.intersection(changed) and not self._reverting \
                and self._controller is not None:   # unconfigured: used on configure
            params.mpc_params(values)          # invalid combinations are refused right here
            params.kite_params(values)
            with self._lock:
                if self._building:
                    raise params.ParameterError(
                        changed[0], 'the solver is being rebuilt for an earlier change: '
                                    'set it again when that is done')
                self._building = True
            previous = {k: self._values[k] for k in changed}
            # started once the change is stored (_after_set): a rebuild that fails at
            # once must not revert before the change it reverts has been applied
            self._pending_rebuild = (dict(values), changed, previous)
        if _live_mpc_names().intersection(changed) and self._controller is not None:
            self._learning.retuned(        # the next step flies it (learning.*: no rebuild)
                self._controller.retune(params.mpc_params(values)))
        self._settings = settings
        self._input = params.input_settings(values)
        if self._operating.uses(changed):
            self._operating.configure(values)   # last: nothing after it refuses the change

    def _after_set(self, _parameters):
        """Start the rebuild of an accepted change now that the node holds the new values."""
        pending, self._pending_rebuild = self._pending_rebuild, None
        if pending is not None:
            threading.Thread(target=self._rebuild, args=pending, name='mpc_rebuild',
                             daemon=True).start()

    def _rebuild(self, values, changed, previous):
        """Build a new MpcController on this thread and swap it in, or revert the change."""
        t0 = time.perf_counter()
        try:
            new = self._make_controller(values, rebuild=True)
        except Exception as exc:
            self._rebuild_failures += 1
            self.get_logger().error(f"cannot rebuild the MPC for {', '.join(changed)}: {exc}; "
                                    'keeping the running one and reverting the change')
            self._reverting = True
            try:
                self.set_parameters([Parameter(k, value=v) for k, v in previous.items()])
            finally:
                self._reverting = False
                with self._lock:
                    self._building = False
            return
        with self._lock:
            # live mode, monitor verdict and counts, what was learned (kite_mpc.residual)
            self._learning.handed_over(new.continue_from(self._controller))
            old, self._controller = self._controller, new
            self._building = False
        threading.Thread(target=self._close_when_idle, args=(old,), daemon=True).start()
        self._rebuilds += 1
        self.get_logger().info(f"rebuilt the MPC for {', '.join(changed)} in "
                               f'{(time.perf_counter() - t0) * 1e3:.0f} ms and swapped it in')

    @staticmethod
    def _close_when_idle(controller, timeout=5.0):
        """Close a replaced MpcController once its last solve has finished."""
        end = time.monotonic() + timeout
        while getattr(controller, 'busy', False) and time.monotonic() < end:
            time.sleep(0.01)
        controller.close()

    def _open_record(self, path):
        try:
            self._record = recorder.TickRecorder(path, self._settings.sample_period)
        except OSError as exc:
            raise params.ParameterError('record_file', f'cannot write {path!r}: {exc}') from exc

    def add_tick_listener(self, listener):
        """Call ``listener(tick)`` after every tick that published (from the timer thread)."""
        self._listeners.append(listener)

    # -- inputs ----------------------------------------------------------------------------
    def _on_guidance(self, msg):
        now_ns = self.get_clock().now().nanoseconds
        try:
            sample = msgs.parse_guidance(msg)
            psi_max = self._values['kite.psi_max']
            if not abs(sample.K_GL) <= psi_max * (1.0 + ROLL_BOUND_SLACK):
                raise msgs.Rejected('out_of_range', f'K_GL {sample.K_GL!r} rad outside '
                                                    f'+-kite.psi_max {psi_max!r} rad')
            self._gate.check(sample.stamp_ns, now_ns, int(self._input.max_future_stamp * 1e9))
        except msgs.Rejected as exc:
            self._health.reject(exc.code, exc.detail)
            return
        self._health.accepted += 1
        self._latest = sample
        self._received = (sample.stamp_ns, now_ns)
        self._trigger.on_guidance(now_ns)

    def _on_state(self, msg):
        try:
            s = msgs.parse_kite_state(msg)
        except msgs.Rejected:
            return   # counted by the guidance node; the record just lacks phi, beta
        self._operating.observe(s)
        if self._record is not None:
            self._record.add_state(s.stamp_ns, s.phi, s.beta)

    # -- the tick ----------------------------------------------------------------------------
    def _on_tick(self):
        self._rebuild_gate.tick_started()    # a rebuild's Python waits until it is done
        try:
            self._tick()
        finally:
            self._rebuild_gate.tick_done()

    def _tick(self):
        t_tick = time.monotonic()
        now_ns = self.get_clock().now().nanoseconds
        settings = self._settings
        if self._last_tick_ns is not None:
            self._stats.jitter.add(abs((now_ns - self._last_tick_ns) * 1e-9
                                       - settings.sample_period))
        self._last_tick_ns = now_ns
        self._ticks += 1
        if not self._active:     # unconfigured or inactive: not armed, nothing goes out
            self._inactive_ticks += 1
            return
        sample = self._latest
        if sample is None:
            self._idle_ticks += 1
            return
        deadline = t_tick + settings.solve_budget     # [s, monotonic] of this tick
        age = (now_ns - sample.stamp_ns) * 1e-9
        result = None
        stale = is_stale(age, settings.state_timeout)
        if stale:
            roll, law, reason = self._stale_command(sample, age, settings)
        else:
            if self._stale_since is not None:
                self.get_logger().info(
                    f'guidance fresh again after {(now_ns - self._stale_since) * 1e-9:.2f} s '
                    'stale: MPC resumes')
                self._stale_since = None
            roll, law, reason, result = self._solve(sample, deadline, age)
        # envelope > manual > the mode's law, rate limited: what goes out (command_output)
        out = self._operating.decide(roll, law, reason, now_ns, None if stale else sample.d,
                                     self._controller)
        stamp, received_ns = self._received
        received = received_ns * 1e-9 if stamp == sample.stamp_ns else math.nan
        send = (out.roll, out.law, out.reason, result, sample, age, now_ns, received, out)
        if settings.publish_at_deadline and deadline > time.monotonic():
            # constant phase: out at tick + budget, from a thread of its own, so that the
            # executor goes on with the node's other callbacks (inputs, /clock) meanwhile
            self._deadline.submit(deadline, send)
        else:
            self._send(*send)

    def _send(self, roll, law, reason, result, sample, age, now_ns, received=math.nan,
              output=None):
        """Publish the tick's command (unless deactivated meanwhile) and account for it."""
        if self._tick_fault is not None and not self._tick_fault.before_publish():
            return    # injected: this tick sends nothing (tests of the timing checks)
        if not self._active:
            return    # deactivated while this tick ran: the command is not sent
        self._pub.publish(msgs.roll_message(roll))
        published_ns = self.get_clock().now().nanoseconds
        tick = Tick(time=(published_ns - self._t0_ns) * 1e-9, tick_time=now_ns * 1e-9,
                    publish_time=published_ns * 1e-9, sample=sample, roll=roll, law=law,
                    reason=reason, input_age=age,
                    latency=(published_ns - sample.stamp_ns) * 1e-9, result=result,
                    received_time=received, output=output, mode=self._operating.mode)
        self._account(tick)

    def _stale_command(self, sample, age, settings):
        if self._stale_since is None:
            self._stale_since = self.get_clock().now().nanoseconds
            self._needs_reset = True
            self.get_logger().error(
                f'guidance stale: newest is {age:.3f} s old (> mpc.state_timeout '
                f'{settings.state_timeout:g} s): holding K_GL for {settings.stale_hold:g} s, '
                f'then loitering with roll {settings.stale_roll:g} rad',
                throttle_duration_sec=1.0)   # a lossy link: at most once a second
        roll, law = stale_command(sample.K_GL, age, settings.state_timeout, settings.stale_hold,
                                  settings.stale_roll)
        return roll, law, REASON_STALE

    def _speed_ahead(self, controller, sample):
        """Return the speed of each shooting interval (mpc.speed_model wind_window), or None."""
        try:
            return speed_profile.for_controller(controller, self._outputs.path, sample.s_q,
                                                sample.speed)
        except (ArithmeticError, ValueError) as exc:   # the tick goes on with the speed held
            self.get_logger().error(f'mpc.speed_model wind_window: no speed profile ({exc}); '
                                    'this tick holds the measured speed',
                                    throttle_duration_sec=5.0)
            return None

    def _solve(self, sample, deadline, age=None):
        """Run the core step within the tick's budget; return (roll, law, reason, result)."""
        with self._lock:
            controller = self._controller
            reset, self._needs_reset = self._needs_reset, False
        if reset:
            controller.reset()
        # MpcController.step never raises and returns by the budget (its own solver
        # thread and deadline, notes §1.6); the node only publishes what it returns.
        # the path's curvature at Q and the law's a_s (eq. 11 on the sphere): u = 0 at x0
        # is then exactly the K_GL the guidance node published
        ahead = self._speed_ahead(controller, sample)
        v, link = self._values, self._plan.link
        # what the link does, measured (kite_mpc.link.LinkEstimate): this state's age if
        # the states come over a link, the plans' downlink delay from the kite's acks
        # (mpc.link_delay >= 0 overrides it); a loopback's few ms are neither: lead 0
        up, self._down = link.lead(sample.stamp_ns, age, v['mpc.compensate_age'],
                                   v['mpc.link_delay'])
        self._warn_clock(link)
        lead = up + self._down           # x0's, its path's: where the kite is when u_0 acts
        linked = lead > 0.0
        kappa = self._plan.curvature(controller, self._outputs.path, sample, ahead,
                                     lead if linked else None)
        result = controller.step(sample.d, sample.eta2, sample.speed, sample.lift,
                                 max(0.0, deadline - time.monotonic()),
                                 curvature=kappa, guidance_accel=sample.a_s,
                                 speed_ahead=ahead, accel_bias=sample.a_bias,
                                 state_age=lead, on_path=self._learning.on_path(
                                     self._outputs.path, sample))
        self._learning.report(result)   # the learner's verdict, a failed profile's line
        overrun = time.monotonic() - deadline
        if overrun > OVERRUN_TOLERANCE:
            self._stats.overran(overrun)
        reason = '' if result.reason is None else str(getattr(result.reason, 'value',
                                                              result.reason))
        if result.law == 'mpc':
            return float(result.roll), 'mpc', reason, result
        # Fallback: the guidance node's own K_GL (eq. 7 at the geometric eta on the
        # sphere); result.roll is the same law from a_s (see guidance_roll_difference).
        # Over a link (x0 ahead of the state): K_GL where x0 is, as the plan's rollout
        return (guidance_at_x0(result, v['kite.psi_max'], sample.K_GL) if linked
                else sample.K_GL), 'guidance', reason, result

    def _warn_clock(self, link):
        if link.clock_fault and not self._clock_warned:
            self._clock_warned = True
            self.get_logger().warning(
                f'the states are {link.uplink:.3f} s old at the tick (median): the kite\'s '
                'and the ground\'s clocks are not synchronised, the link\'s delay is not '
                'compensated (synchronise them: GPS, PTP)')

    def _account(self, tick: Tick):
        self._stats.account(tick)
        self._last_tick = tick
        self._outputs.publish(tick, self._controller.ocp.step)
        self._plan.publish(tick, self._controller.ocp.step, self._down)
        if self._record is not None:
            self._record.add_tick(tick)
        for listener in self._listeners:
            listener(tick)

    def take_status(self):
        """Return (ticks, mpc ticks, cross-track RMS [m]) since the last call, and reset."""
        return self._stats.take_status()

    @property
    def reasons(self):
        """Return the counts of each fallback reason since start."""
        return dict(self._stats.reasons)

    # -- diagnostics ---------------------------------------------------------------------------
    def _on_diagnostics(self):
        now_ns = self.get_clock().now().nanoseconds
        tick = self._last_tick
        stats = self._stats
        controller = self._controller
        values = {
            'ticks': self._ticks, 'ticks_without_guidance': self._idle_ticks, **stats.values(),
            'solve_budget': self._settings.solve_budget, 'solver_rebuilds': self._rebuilds,
            'solver_rebuild_failures': self._rebuild_failures,
            'solver_rebuilding': self._building,
            'solver_handoff': getattr(controller, 'handoff', 'none'),
            'solver_code': getattr(controller, 'solver_code', 'none'),
            'solver_jit': controller is not None and controller.ocp.jit_in_use,
            'accelerator_fallback': '; '.join(f'{d.parameter}: {d.reason}' for d in
                                              getattr(controller, 'degraded', ())) or 'none',
            'lifecycle_state': self._lifecycle, 'inactive_ticks': self._inactive_ticks,
            **self._trigger.values(),
        }
        values.update(self._health.values())
        values.update(diag.monitor_values(controller))
        values.update(self._learning.values(controller))
        values.update(self._plan.link.values())          # the link, measured
        values['link_downlink_planned'] = self._down
        values.update(self._operating.values(now_ns))   # mode, manual, envelope, rate limit
        values['fault_injection'] = self._fault_mode or 'off'
        values['tick_fault'] = self._tick_fault.label if self._tick_fault else 'off'
        if tick is not None:
            values.update({'last_law': tick.law, 'last_reason': tick.reason or 'none',
                           'last_roll_cmd': tick.roll})
            if tick.result is not None:
                values['last_solve_time'] = float(tick.result.solve_time)
        latest = self._latest
        if latest is None:
            level, text = diag.WARN, 'no guidance received yet: no roll_cmd published'
        else:
            age = (now_ns - latest.stamp_ns) * 1e-9
            values['input_age'] = age
            if age > self._settings.state_timeout:
                phase = ('holding the last K_GL' if age <= self._settings.state_timeout +
                         self._settings.stale_hold else
                         f'loitering (roll {self._settings.stale_roll:g} rad)')
                level, text = diag.ERROR, f'guidance stale ({age:.2f} s old): {phase}'
            elif stats.misses:
                level = diag.WARN
                text = (f'{stats.misses} deadline misses in the last period '
                        f'(budget {self._settings.solve_budget * 1e3:.1f} ms): guidance '
                        'command sent instead')
            else:
                share = values['mpc_share']
                text = f'running; MPC command on {100 * share:.0f} % of the ticks'
                level = diag.OK
        if not self._active:
            level = diag.WARN
            step = 'configure' if controller is None else 'activate'
            text = (f'{self._lifecycle}: no roll_cmd is sent (ros2 lifecycle set '
                    f'{self.get_fully_qualified_name()} {step})')
        elif latest is not None:
            level, text = self._operating.status(level, text)   # envelope, manual first
        if self._fault_mode:
            level, text = max(level, diag.WARN), f'FAULT INJECTION {self._fault_mode}: {text}'
        if self._tick_fault is not None:
            level = max(level, diag.WARN)
            text = f'FAULT INJECTION {self._tick_fault.label}: {text}'
        stats.reset_window()
        status = diag.status(f'{self.get_fully_qualified_name()}: mpc', level, text, values)
        self._diag_pub.publish(diag.array(self.get_clock().now().to_msg(), [status]))

    def close(self):
        """Stop the timer, close the controller and the record."""
        self._trigger.cancel()
        self._deadline.stop()
        self._active = False
        with self._lock:
            controller = self._controller
        if controller is not None:
            self._learning.save(controller)
            controller.close()
        if self._record is not None:
            self._record.close()
            self._record = None


def main(args=None):
    """Run the MPC node until Ctrl-C / SIGTERM; return the exit code."""
    return runtime.run(lambda stop: [MpcNode()], args=args, name='mpc')


if __name__ == '__main__':
    raise SystemExit(main())
