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
Benchmark of the whole MpcController.step (issue 4 item 7).

For each solver (``+jit``: CasADi code generation, compiled once and cached;
``+gen``: with fatrop+jit, the whole solver compiled from CasADi's generated C code
instead of CasADi's plugin calling the compiled NLP functions; ``+native``: the solve
handed to the native worker thread of ``kite_mpc.handoff`` instead of a Python thread)
and each N,
the whole ``step`` call (Python overhead, baseline rollout, warm start, worker hand-off,
acceptance) is timed on

* ``loop``: receding-horizon closed loops; the plant is the paper's local model
  (eq. 10) with the applied lateral acceleration held over the sample period, flown
  from random initial states in S, with a random heading kick every 2 s so the loop
  keeps leaving the path and coming back;
* ``random``: independent random states in S (``reset()`` before each: cold solves
  from the u = 0 guess).

Columns: median / p90 / p99 / max of the step time, the share of steps within 1 ms,
p99 relative to the default configuration (``--default``: the shipped solver and jit
setting; same N and scenario), median and p99 of the best of ``--repeats`` runs of each
step from the same state (the step's own cost: a host stall hits one run, rarely all;
the spin probe printed first says how often the host stalls this machine), the share
of steps that sent the MPC command, the mean
objective improvement over the u = 0 rollout (over all steps, a fallback counting 0),
solver iterations (median), and the fallback reasons.

The step is timed in ``mpc.mode`` ``mpc`` (``--mode``; the shipped ``auto`` hands over to
K_GL, with no solve, whenever the model monitor trips, and this synthetic loop trips it:
its rows would time fallbacks instead of solves).  Every row says which mode it timed and
its MPC share; a row whose share of steps that solved and sent the MPC command is below
``--min-mpc-share`` makes the run fail (exit 1, the rows named): its times are not those
of the solve.

Every configuration starts from the shipped parameters: ``config/kite_mpc.yaml``
(``--params-file``) read through ``kite_mpc.nodes.parameters`` (``mpc.*`` into
MpcParams, ``kite.*``, ``guidance.lookahead``, ``mpc.sample_period`` and, as the step
budget, ``mpc.solve_budget``); only the solver, the jit flag, the solver code and the
hand-off and ``+rti`` (``iteration_mode`` rti: real-time iteration) vary per row (``--set``
overrides further fields).  The values used are printed.

``--learning`` adds, after each configuration's rows, the same configuration with
``learning.enabled`` and an active learned profile (``+learn``; issues 31, 38): a synthetic
periodic residual and speed on the shipped eight, the kite's Q moving along it at its speed.
In the loops the plant has that residual for both rows (the same kite; with learning the
MPC's model knows it, as after learning, without it does not); its step time includes the
learning work the step does itself (``on_path``: the learner's sample, taken while the
worker solves, the learned speeds and the horizon's residual profile), the ``lrn %`` column
the share of its steps the profile acted on, and a closing table the ratios of its median
and p99 to the row without learning.  The two rows are measured side by side: their loops
(and chunks of 10 random states) take turns, the same draws for both, so a drift of the
machine's speed over the run falls on both alike.

Run: ``. scripts/env.sh && python benchmarks/mpc_step.py`` (``--quick`` for a short run).
Numbers measured while other processes share the cores are noisy.  By default the steps
follow each other at once (the step's cost with warm caches); ``--paced`` starts them delta
apart, as the mpc node's timer does, which on a virtual machine whose CPUs idle in between
costs more (caches and CPUs gone cold).
"""

import argparse
from collections import Counter
from dataclasses import fields, replace
import math
import os
from pathlib import Path
import sys
import time

import host_stalls
import numpy as np

from kite_mpc import local_model as lm
from kite_mpc import residual
from kite_mpc.mpc import FallbackReason, MpcController
from kite_mpc.mpc_inputs import OnPath
from kite_mpc.nodes.parameters import kite_params, load_layered, mpc_params, path_params
from kite_mpc.nodes.parameters import plant_params
from kite_mpc.path import make_path

#: the shipped defaults (the file every node loads first)
PARAMS_FILE = Path(__file__).resolve().parents[1] / 'config' / 'kite_mpc.yaml'
SPEEDS = (15.0, 35.0)       # [m/s] range of the frozen speed
LOOKAHEAD = 20.0            # [m] L0 (overwritten from the parameters file in main)
SAMPLE_PERIOD = 0.05        # [s] delta (overwritten from the parameters file in main)
PACED = False               # steps delta apart, as the node's timer calls them (--paced)
KICK_PERIOD = 2.0           # [s] heading kick in the closed loops
KICK_STD = 0.6              # [rad] std of the kick
MIN_MPC_SHARE = 0.5         # [-] a row below this share of MPC commands fails the run


def random_states(rng, n, lookahead):
    """Return n random (d, eta2, v) in S: |d| <= 3 L0, eta2 uniform, v uniform."""
    d = rng.uniform(-3.0, 3.0, n) * lookahead
    eta2 = rng.uniform(-math.pi, math.pi, n)
    v = rng.uniform(*SPEEDS, n)
    return d, eta2, v


def plant_step(d, eta2, v, accel, dt, substeps=5, side=0.0):
    """Advance the local model (eq. 10) over dt with the lateral acceleration held.

    ``side`` [m/s^2]: a side force across the path the model lacks (the learned residual's
    truth in the ``+learn`` rows), acting as ``side cos(eta2)``.
    """
    h = dt / substeps

    def f(x):
        return np.array([v * math.sin(x[1]), -(accel + side * math.cos(x[1])) / v])

    x = np.array([d, eta2])
    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return float(x[0]), float(lm.wrap_angle(x[1]))


def pace(ctrl, t_step):
    """
    Wait like the node's timer would before the next step.

    With ``PACED`` (``--paced``) every step starts delta after the previous one, as in the mpc
    node: the machine idles in between.  Without, the next step follows at once, unless a
    solve is still running: then it comes delta later, when the node's next tick would.
    """
    if PACED or ctrl.busy:
        time.sleep(max(0.0, t_step + SAMPLE_PERIOD - time.perf_counter()))


def timed_step(ctrl, repeats, *args, **kwargs):
    """
    Return (result, best step time): the step run ``repeats`` times from the same state.

    The step is deterministic (same state, warm start and input: same answer), so the
    replays do the same work and their shortest time is the step's cost without the
    host's stalls; the first run's result (and its time) is what the loop uses.  A
    replay is skipped when the first run left a solve running (it would answer LATE).
    """
    saved = ctrl.checkpoint()        # the controller's warm start and step counter
    first = ctrl.step(*args, **kwargs)
    best = first.step_time
    for _ in range(repeats - 1):
        if ctrl.busy:
            break
        after = ctrl.checkpoint()
        ctrl.restore(saved)          # (the learner sees the same stamp: not learned again)
        again = ctrl.step(*args, **kwargs)
        ctrl.restore(after)
        if again.law == first.law and again.iterations == first.iterations:
            best = min(best, again.step_time)
    return first, best


def synthetic_residual(kite, sigma, speed=25.0):
    """Return the ``+learn`` rows' residual [m/s^2] at s / L = ``sigma`` (abar at ``speed``)."""
    abar = lm.accel_bound(kite.lift_force(speed), kite.mass, kite.psi_max)
    wave = 2.0 * math.pi * sigma
    return abar * (0.3 * math.sin(wave) + 0.15 * math.cos(2.0 * wave))


def learn_profile(learner, length, kite, speed=25.0, samples=2000):
    """
    Give ``learner`` an active profile on a path of ``length`` [m] (``+learn`` rows).

    A known periodic residual r = abar (0.3 sin 2 pi sigma + 0.15 cos 4 pi sigma) and speed
    v = ``speed`` (1 + 0.2 sin 2 pi sigma), abar the lift's bound at ``speed``, fed to the
    learner's least squares as exact samples over the whole eight (every segment covered).
    """
    p = learner.params
    learner.reset(length)
    abar = lm.accel_bound(kite.lift_force(speed), kite.mass, kite.psi_max)
    for sigma in np.linspace(0.0, 1.0, samples, endpoint=False):
        phi = residual.basis(p.basis, p.size, sigma)[0]
        wave = 2.0 * math.pi * sigma
        learner.accel.add(phi, synthetic_residual(kite, sigma, speed), 1.0)
        learner.speed.add(phi, speed * (1.0 + 0.2 * math.sin(wave)), 1.0)
        learner.counts += residual.basis('hat', p.size, sigma)[0]
        learner.accepted += 1
    learner.tracking = True
    # the benchmark's states reach |d| = 3 L0: its tracking window (|d| <= lookahead) too
    learner.lookahead = 4.0 * learner.lookahead
    if not learner.applies(abar):
        raise SystemExit('mpc_step: the synthetic learned profile does not act')


def learning_params(learning):
    """
    Return the ``+learn`` rows' learning settings: ``learning`` on, acting on every state.

    The benchmark's random states are mostly outside the learner's tracking window
    (|eta2| > eta2_max) and its plant lacks the profile (its innovations would turn the
    confidence gate off), where the correction is off by design: these rows time it on
    (eta2_max pi, no speed floor, confidence gate off; :func:`learn_profile` widens the
    window in d); the ``lrn %`` column says how often it acted.
    """
    return replace(learning, enabled=True, eta2_max=math.pi, min_speed=0.0, confidence=0.0)


def learned_step(ctrl, repeats, path, s_q, d, eta2, v, lift, budget, stamp=math.nan):
    """
    Return (result, best time, step time, profile acts) of one step.

    With a path and learning on (``ctrl.learner``) the step gets where the state is
    (``on_path``, the state's ``stamp``) and does the learning itself (its sample, the
    learned speeds, the residual profile), as in the node; the profile acts when the
    learner says so (its verdict and ``applies``).  Without either: a plain step.
    """
    if path is None or ctrl.learner is None:
        r, best = timed_step(ctrl, repeats, d, eta2, v, lift, budget)
        return r, best, r.step_time, False
    r, best = timed_step(ctrl, repeats, d, eta2, v, lift, budget,
                         on_path=OnPath(path, s_q, stamp=stamp, curvature=0.0))
    acts = ctrl.learner.applies(lm.accel_bound(lift, ctrl.kite.mass, ctrl.kite.psi_max))
    return r, best, r.step_time, bool(acts)


def run_loops(ctrl, kite, rng, loops, steps, budget, repeats=1, path=None):
    """
    Return (result, best time, step time, profile acts) of every step of closed loops.

    From random states; ``path`` (``--learning``): Q moves along it at the kite's speed and
    the plant has the residual the ``+learn`` rows' profile learned
    (:func:`synthetic_residual`), for the rows with learning and without alike (the same
    kite, the MPC knowing its residual or not); with learning on the step learns and
    predicts with the profile (:func:`learned_step`).
    """
    out = []
    kick_every = int(round(KICK_PERIOD / SAMPLE_PERIOD))
    for d, eta2, v in zip(*random_states(rng, loops, ctrl.lookahead)):
        ctrl.reset()
        lift = kite.lift_force(v)
        s_q = float(rng.uniform(0.0, path.length)) if path is not None else 0.0
        for k in range(steps):
            if k > 0 and k % kick_every == 0:
                eta2 = float(lm.wrap_angle(eta2 + rng.normal(0.0, KICK_STD)))
            t = time.perf_counter()
            row = learned_step(ctrl, repeats, path, s_q, d, eta2, v, lift, budget,
                               stamp=k * SAMPLE_PERIOD)
            out.append(row)
            pace(ctrl, t)
            side = synthetic_residual(kite, s_q / path.length) if path is not None else 0.0
            d, eta2 = plant_step(d, eta2, v, row[0].accel, SAMPLE_PERIOD, side=side)
            if path is not None:
                s_q = (s_q + v * math.cos(eta2) * SAMPLE_PERIOD) % path.length
    return out


def run_random(ctrl, kite, rng, n, budget, repeats=1, path=None):
    """Return (result, best time, step time, profile acts) of independent cold steps."""
    out = []
    for i, (d, eta2, v) in enumerate(zip(*random_states(rng, n, ctrl.lookahead))):
        ctrl.reset()
        s_q = float(rng.uniform(0.0, path.length)) if path is not None else 0.0
        t = time.perf_counter()
        out.append(learned_step(ctrl, repeats, path, s_q, d, eta2, v, kite.lift_force(v),
                                budget, stamp=float(i)))     # each a new state
        pace(ctrl, t)
    return out


def summarize(timed):
    """Return the statistics of a list of (MpcResult, best time, step time, profile acts)."""
    results = [r for r, *_ in timed]
    t = np.array([row[2] for row in timed]) * 1e3
    best = np.array([row[1] for row in timed]) * 1e3
    sent = np.array([r.law == 'mpc' for r in results])
    impr = np.array([(1.0 - r.objective / r.baseline_objective)
                     if r.law == 'mpc' and r.baseline_objective > 0 else 0.0 for r in results])
    its = [r.iterations for r in results if r.iterations >= 0]
    solves = [r.solve_time * 1e3 for r in results if math.isfinite(r.solve_time)]
    reasons = Counter(r.reason.value for r in results if r.reason is not None)
    return {'n': len(results), 'median': float(np.median(t)),
            'p90': float(np.percentile(t, 90)), 'p99': float(np.percentile(t, 99)),
            'p99_best': float(np.percentile(best, 99)), 'med_best': float(np.median(best)),
            'max': float(t.max()), 'within': float(np.mean(t <= 1.0)),
            'accept': float(sent.mean()), 'impr': float(impr.mean()),
            'iters': float(np.median(its)) if its else math.nan, 'reasons': reasons,
            'solve': float(np.median(solves)) if solves else math.nan,
            'learned': float(np.mean([row[3] for row in timed]))}


def config_label(prm):
    """Return the configuration name of MpcParams: solver[+jit][+gen][+native][+rti]."""
    generated = prm.generated_solver and prm.jit and prm.solver == 'fatrop'
    return (prm.solver + ('+jit' if prm.jit else '') + ('+gen' if generated else '')
            + ('+native' if prm.native_handoff else '')
            + ('+rti' if prm.iteration_mode == 'rti' else ''))


def configurations(names, defaults):
    """Yield (label, MpcParams) for 'solver[+jit][+gen][+native][+rti]' names."""
    for name in names:
        solver, *flags = name.split('+')
        unknown = set(flags) - {'jit', 'gen', 'native', 'rti'}
        if unknown:
            raise SystemExit(f'{name}: unknown flag(s) {sorted(unknown)} '
                             '(jit, gen, native, rti)')
        if 'gen' in flags and not (solver == 'fatrop' and 'jit' in flags):
            raise SystemExit(f'{name}: +gen (the generated solver) needs fatrop+jit')
        yield name, replace(defaults, solver=solver, jit='jit' in flags,
                            generated_solver='gen' in flags,
                            native_handoff='native' in flags,
                            iteration_mode='rti' if 'rti' in flags else 'converged')


def override(prm, items):
    """Return MpcParams with FIELD=VALUE overrides (bools: 1/true/yes, else false)."""
    for item in items:
        key, _, value = item.partition('=')
        kind = type(getattr(prm, key))
        prm = replace(prm, **{key: (value.lower() in ('1', 'true', 'yes'))
                              if kind is bool else kind(value)})
    return prm


def with_learning(configs, learning):
    """Yield [(label, MpcParams)] per configuration: learning off, and on (``+learn``) if asked."""
    for label, prm in configs:
        pair = [(label, replace(prm, learning=replace(prm.learning, enabled=False)))]
        if learning:
            pair.append((label + '+learn', replace(prm, learning=learning_params(prm.learning))))
        yield pair


def interleaved(ctrls, chunks, run):
    """
    Return each controller's rows of ``run(ctrl, rng)``, the controllers taking turns.

    ``chunks`` rngs' seeds: chunk i of every controller flies the same draws
    (``numpy.random.default_rng(seed_i)``), one controller after the other, so that a
    drift of the machine's speed over the run (host stalls, a neighbour's load) falls on
    the rows with learning and without alike: their ratio is measured side by side.
    """
    out = [[] for _ in ctrls]
    for seed in chunks:
        for rows, ctrl in zip(out, ctrls):
            rows.extend(run(ctrl, np.random.default_rng(seed)))
    return out


def print_learning_ratios(rows):
    """Print the median and p99 of each +learn row over its row without learning."""
    stats = {(n, lab, sc): s for n, lab, sc, s, _, _ in rows}
    print('# learning on (active profile) / off, same run: '
          'median ratio, p99 ratio (best-of-repeats median, p99 ratio); the solver call '
          'alone: median off -> on [ms]')
    for (n, lab, sc), s in stats.items():
        off = stats.get((n, lab[:-len('+learn')], sc)) if lab.endswith('+learn') else None
        if off is not None:
            print(f'#   {lab:<28}N={n:<3}{sc:<7} {s["median"] / off["median"]:.2f} '
                  f'{s["p99"] / off["p99"]:.2f}  ({s["med_best"] / off["med_best"]:.2f} '
                  f'{s["p99_best"] / off["p99_best"]:.2f}); solver {off["solve"]:.3f} -> '
                  f'{s["solve"]:.3f} ms')


def main(argv=None):
    """Run the benchmark and print the table; return 0, 1 (a row of few MPC commands) or 2."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--quick', action='store_true', help='few steps, N = 20 only')
    ap.add_argument('--solvers',
                    default='fatrop+jit+gen+native,fatrop+jit+native,fatrop+jit,fatrop,'
                            'ipopt+jit,ipopt,sqpmethod+jit,sqpmethod',
                    help='comma separated, e.g. fatrop,fatrop+jit,fatrop+jit+gen+native,ipopt')
    ap.add_argument('--intervals', default='10,20,40', help='comma separated N')
    ap.add_argument('--loops', type=int, default=6, help='closed loops per configuration')
    ap.add_argument('--loop-steps', type=int, default=200, help='steps per closed loop')
    ap.add_argument('--states', type=int, default=500, help='random states per configuration')
    ap.add_argument('--params-file', action='append', default=[], metavar='YAML',
                    help='parameter file read over the shipped kite_mpc.yaml as the nodes '
                         'read --params-file (/** and node sections; repeat for several, in '
                         'order), e.g. config/realistic_kite.yaml or ros2 param dump output')
    ap.add_argument('--namespace', default='',
                    help='namespace of the nodes for the node sections of --params-file')
    ap.add_argument('--budget', type=float, default=None,
                    help='[s] step budget (default: mpc.solve_budget of the parameters file)')
    ap.add_argument('--cost', default=None, help='lyapunov | quadratic (default: file)')
    ap.add_argument('--cache-dir', default=None, help="compiled-code cache (default: file)")
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--repeats', type=int, default=3,
                    help='runs of every step from the same state; "best" columns: the '
                         'shortest of them (the step without host stalls)')
    ap.add_argument('--default', default=None,
                    help='configuration the p99/def column refers to (default: the file\'s '
                         'mpc.solver, +jit if mpc.jit, +native if mpc.native_handoff)')
    ap.add_argument('--set', action='append', default=[], metavar='FIELD=VALUE',
                    help='override an MpcParams field for every configuration')
    ap.add_argument('--mode', choices=('mpc', 'auto', 'guidance'), default='mpc',
                    help="mpc.mode of every configuration (default mpc: every step solves; "
                         "the file's, e.g. the shipped auto, falls back without a solve "
                         'while the model monitor has handed over)')
    ap.add_argument('--min-mpc-share', type=float, default=MIN_MPC_SHARE,
                    help='fail (exit 1) if a row sent the MPC command on fewer than this '
                         'share of its steps (default %(default)s)')
    ap.add_argument('--paced', action='store_true',
                    help='start the steps delta apart, as the mpc node\'s timer does (the '
                         'machine idles in between; the replays of --repeats follow at once)')
    ap.add_argument('--learning', action='store_true',
                    help='after each configuration, the same with learning on and an active '
                         'learned profile (+learn rows, issue 31) and the ratios of its '
                         'median and p99 to the row without')
    args = ap.parse_args(argv)
    if args.quick:
        args.intervals, args.loops, args.loop_steps, args.states = '20', 2, 100, 100
    global LOOKAHEAD, SAMPLE_PERIOD, PACED
    PACED = args.paced
    try:        # the nodes' reader: a name no kite_mpc node declares stops here (exit 2)
        values = load_layered(str(PARAMS_FILE), *args.params_file, namespace=args.namespace)
    except (OSError, ValueError) as exc:
        print(f'mpc_step: {exc}', file=sys.stderr)
        return 2
    kite = kite_params(values)
    LOOKAHEAD = float(values['guidance.lookahead'])
    SAMPLE_PERIOD = float(values['mpc.sample_period'])
    if args.budget is None:
        args.budget = float(values['mpc.solve_budget'])
    defaults = mpc_params(values)
    if args.cost is not None:
        defaults = replace(defaults, cost=args.cost)
    if args.cache_dir is not None:
        defaults = replace(defaults, cache_dir=args.cache_dir)
    default_label = args.default or config_label(defaults)
    defaults = override(replace(defaults, mode=args.mode), args.set)
    names = [s.strip() for s in args.solvers.split(',') if s.strip()]
    if default_label not in names:
        names.insert(0, default_label)
    print(f'# kite_mpc MPC step benchmark: {" ".join(sys.argv[1:]) or "(defaults)"}')
    print(f'# default: {default_label}; L0 = {LOOKAHEAD} m, delta = {SAMPLE_PERIOD} s, '
          f'v in {SPEEDS} m/s, budget {args.budget * 1e3:.0f} ms, cost {defaults.cost}, '
          f'T = {defaults.horizon} s, mode {defaults.mode}; load average {os.getloadavg()[0]:.2f} at start; '
          + ('steps delta apart (--paced)' if PACED else 'steps back to back'))
    print(f"# parameters from {' then '.join([str(PARAMS_FILE)] + args.params_file)}: {kite}")
    print('# MpcParams: ' + ', '.join(f'{f.name}={getattr(defaults, f.name)!r}'
                                      for f in fields(defaults)))
    print(f'# {host_stalls.describe(host_stalls.probe())}')
    rows = []
    path = make_path(path_params(values), plant_params(values).tether_length) \
        if args.learning else None
    chunk = 10                   # random states a turn (--learning: the rows alternate)
    for n_int in [int(s) for s in args.intervals.split(',')]:
        configs = configurations(names, replace(defaults, intervals=n_int))
        for pair in with_learning(configs, args.learning):
            ctrls, builds = [], []
            try:
                for label, prm in pair:
                    t = time.perf_counter()
                    ctrls.append(MpcController(prm, kite, LOOKAHEAD, SAMPLE_PERIOD))
                    builds.append(time.perf_counter() - t)
                    if ctrls[-1].learner is not None:
                        learn_profile(ctrls[-1].learner, path.length, kite)
                for ctrl in ctrls:
                    rng = np.random.default_rng(args.seed)
                    run_random(ctrl, kite, rng, 10, args.budget, path=path)       # warm-up
                loops = interleaved(ctrls, [(args.seed + 1, i) for i in range(args.loops)],
                                    lambda c, rng: run_loops(c, kite, rng, 1, args.loop_steps,
                                                             args.budget, args.repeats, path))
                rands = interleaved(ctrls, [(args.seed + 2, i)
                                            for i in range(-(-args.states // chunk))],
                                    lambda c, rng: run_random(c, kite, rng, chunk, args.budget,
                                                              args.repeats, path))
            finally:
                for ctrl in ctrls:
                    ctrl.close()
            for (label, _), ctrl, build, loop, rand in zip(pair, ctrls, builds, loops, rands):
                compiled = bool(ctrl.ocp.compiled)
                rows.append((n_int, label, 'loop', summarize(loop), build, compiled))
                rows.append((n_int, label, 'random', summarize(rand[:args.states]), build,
                             compiled))
                print(f'# done N={n_int} {label} (build {build:.1f} s'
                      f'{", compiled" if compiled else ""})', flush=True)
    ref = {(n, sc): s['p99'] for n, lab, sc, s, _, _ in rows if lab == default_label}
    head = (f'{"solver":<22}{"N":>4} {"scenario":<8}{"mode":>5}{"steps":>6}{"med ms":>8}'
            f'{"p90 ms":>8}{"p99 ms":>8}{"max ms":>8}{"<=1ms %":>8}{"p99/def":>8}'
            f'{"med bst":>8}{"p99 bst":>8}{"mpc %":>7}{"impr %":>7}{"iters":>6}{"lrn %":>6}'
            '  fallbacks')
    print(head)
    print('-' * len(head))
    for n_int, label, sc, s, build, compiled in rows:
        reasons = ' '.join(f'{k}={v}' for k, v in sorted(s['reasons'].items())) or '-'
        ratio = s['p99'] / ref[(n_int, sc)] if (n_int, sc) in ref else math.nan
        print(f'{label:<22}{n_int:>4} {sc:<8}{defaults.mode:>5}{s["n"]:>6}'
              f'{s["median"]:>8.3f}{s["p90"]:>8.3f}{s["p99"]:>8.3f}{s["max"]:>8.2f}'
              f'{100 * s["within"]:>8.1f}{ratio:>8.2f}{s["med_best"]:>8.3f}'
              f'{s["p99_best"]:>8.3f}{100 * s["accept"]:>7.1f}{100 * s["impr"]:>7.1f}'
              f'{s["iters"]:>6.0f}{100 * s["learned"]:>6.0f}  {reasons}')
    if args.learning:
        print_learning_ratios(rows)
    late = sum(s['reasons'].get(FallbackReason.LATE.value, 0) for *_, s, _, _ in rows)
    print(f'# late steps in total: {late}')
    low = [f'{label} N={n_int} {sc} ({100 * s["accept"]:.1f} %)'
           for n_int, label, sc, s, _, _ in rows if not s['accept'] >= args.min_mpc_share]
    if low:
        print(f'mpc_step: FAILED: the MPC command went out on fewer than '
              f'{100 * args.min_mpc_share:.0f} % of the steps of {len(low)} row(s), whose '
              f'times are mostly fallbacks, not solves: {"; ".join(low)}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
