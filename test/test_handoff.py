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

"""The native hand-off (kite_mpc.handoff): its states, timeouts and failures, without ROS."""

import ctypes
from dataclasses import replace
import math
import time

import casadi as ca
import numpy as np
import pytest

from kite_mpc.handoff import ARMED, DONE, IDLE, load_library, NativeHandoff, RUNNING
from kite_mpc.codegen import compile_cached
from kite_mpc.mpc import FallbackReason, MpcController, MpcParams
from kite_mpc.workers import Job as _Job, NativeJob as _NativeJob
from test_mpc import BUDGET, closed_loop, DELTA, KITE, L0, wait_until_idle


#: test jobs: sleep data[0] seconds then count in data[1]; or throw
TEST_JOBS = r'''
#include <ctime>
#include <stdexcept>
extern "C" void kite_test_sleep(void *p) {
  double *data = static_cast<double *>(p);
  timespec t;
  t.tv_sec = static_cast<time_t>(data[0]);
  t.tv_nsec = static_cast<long>((data[0] - static_cast<double>(t.tv_sec)) * 1e9);
  nanosleep(&t, nullptr);
  data[1] += 1.0;
}
extern "C" void kite_test_throw(void *p) {
  static_cast<double *>(p)[1] += 1.0;
  throw std::runtime_error("solver exploded");
}
'''


@pytest.fixture(scope='module')
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp('handoff_cache')


@pytest.fixture(scope='module')
def jobs(cache):
    path, _ = compile_cached('kite_test_jobs', lambda p: p.write_text(TEST_JOBS), cache, 'gcc',
                             '-O1', suffix='.cpp', libs=('-lstdc++',))
    return ctypes.CDLL(str(path))


def handoff_for(jobs, cache, name, seconds=0.0, arm_spin=0.002, wake_ahead=True):
    """Return (NativeHandoff running jobs.<name> on data, data = [seconds, count])."""
    data = np.array([seconds, 0.0])
    address = ctypes.cast(getattr(jobs, name), ctypes.c_void_p).value
    lib = load_library(cache, 'gcc', '-O1')
    return NativeHandoff(lib, address, data.ctypes.data, arm_spin, keep=data,
                         wake_ahead=wake_ahead), data


def test_a_casadi_function_buffer_is_evaluated_by_the_native_worker(cache):
    x = ca.SX.sym('x', 3)
    f = ca.Function('f', [x], [2.0 * x + 1.0, ca.sumsqr(x)])
    buf, trigger = f.buffer()
    arg, out, out2 = np.array([1.0, -2.0, 0.5]), np.zeros(3), np.zeros(1)
    buf.set_arg(0, memoryview(arg))
    buf.set_res(0, memoryview(out))
    buf.set_res(1, memoryview(out2))
    h = NativeHandoff.for_buffer(buf, 0.002, cache, 'gcc', '-O1')
    try:
        assert h.state == IDLE and not h.busy
        for k in range(3):
            arg[0] = float(k)
            assert h.submit()
            assert h.wait(5.0, 0.001)
            np.testing.assert_array_equal(out, 2.0 * arg + 1.0)
            assert out2[0] == pytest.approx(float(arg @ arg))
            start, end, raised = h.last()
            assert not raised and start <= end <= time.perf_counter()   # one clock
    finally:
        h.stop()
    assert not h.is_alive()


@pytest.mark.wallclock     # wall-clock bounds: a host stall can break one try
def test_a_running_job_makes_the_caller_time_out_on_time_and_refuses_a_second_one(jobs, cache):
    h, data = handoff_for(jobs, cache, 'kite_test_sleep', seconds=0.3)
    try:
        assert h.arm() and h.state == ARMED
        assert h.submit()
        t = time.perf_counter()
        assert not h.wait(0.03, 0.01)                 # spins 10 ms, sleeps the rest
        waited = time.perf_counter() - t
        assert 0.03 <= waited < 0.03 + 0.05           # slack: a loaded 2-core VM
        assert h.busy and h.state == RUNNING
        assert not h.submit() and not h.arm()         # never a second job in flight
        assert h.wait(5.0)
        assert h.state == DONE and not h.busy and data[1] == 1.0
        start, end, raised = h.last()
        assert end - start >= 0.3 and not raised
        assert h.submit() and h.wait(5.0) and data[1] == 2.0    # the next one runs
    finally:
        h.stop()


@pytest.mark.wallclock     # wall-clock bounds: a host stall can break one try
def test_a_blocked_wait_and_an_armed_idle_worker_do_not_burn_the_cpu(jobs, cache):
    h, data = handoff_for(jobs, cache, 'kite_test_sleep', seconds=0.2, arm_spin=0.01)
    try:
        cpu = time.process_time()
        assert h.submit() and h.wait(5.0, 0.0)        # no spin: sleeps on the futex
        assert time.process_time() - cpu < 0.1        # vs 0.2 s if it had spun
        cpu = time.process_time()
        assert h.arm()
        time.sleep(0.3)                               # armed, but no job comes
        assert time.process_time() - cpu < 0.1        # spun 10 ms, then slept
        assert h.state == ARMED
        data[0] = 0.0
        assert h.submit() and h.wait(5.0)             # an armed, sleeping worker still wakes
        assert data[1] == 2.0
    finally:
        h.stop()


def test_a_cpp_exception_of_the_job_is_reported_and_the_worker_goes_on(jobs, cache):
    h, data = handoff_for(jobs, cache, 'kite_test_throw')
    try:
        for k in (1, 2):
            job = _NativeJob(None, k, 1, h, None)
            assert h.submit()
            assert job.wait(5.0, 0.001) and job.finished
            assert isinstance(job.error, RuntimeError) and 'C++ exception' in str(job.error)
            assert math.isfinite(job.solve_time) and data[1] == k
    finally:
        h.stop()
    assert not h.is_alive()


def test_stop_ends_an_armed_or_sleeping_worker(jobs, cache):
    for arm in (False, True):
        h, _ = handoff_for(jobs, cache, 'kite_test_sleep', arm_spin=10.0)
        if arm:
            assert h.arm()
        h.stop(timeout=2.0)
        assert not h.is_alive()
        assert not h.submit() and not h.wait(0.01)


@pytest.mark.parametrize('code', ['plugin', 'generated'])
def test_native_and_python_hand_offs_give_the_same_steps(code):
    """The same closed loop through both workers: bit for bit the same commands."""
    solver = {'plugin': dict(generated_solver=False),
              'generated': dict(jit=True, generated_solver=True)}[code]

    def fly(native):
        prm = replace(MpcParams(), intervals=10, native_handoff=native, **solver)
        ctrl = MpcController(prm, KITE, L0, DELTA)
        try:
            assert ctrl.handoff == ('native' if native else 'python')
            assert ctrl.solver_code == code
            return closed_loop(ctrl, 25, d=30.0, eta2=0.7)[0]
        finally:
            ctrl.close()
    native, python = fly(True), fly(False)
    assert sum(r.law == 'mpc' for r in native) >= 20
    for a, b in zip(native, python):
        assert (a.roll, a.law, a.reason, a.iterations) == (b.roll, b.law, b.reason, b.iterations)
        np.testing.assert_array_equal(a.controls, b.controls)
        assert a.solve_time > 0.0 and a.solve_time < a.step_time or a.law == 'guidance'


def test_late_native_answer_falls_back_late_and_warm_starts_the_next_step():
    ctrl = MpcController(replace(MpcParams(), native_handoff=True), KITE, L0, DELTA)
    ocp, loaded = ctrl.ocp, []
    real_load = ocp.load
    ocp.load = lambda request: (loaded.append(request), real_load(request))
    lift = KITE.lift_force(25.0)
    budget = ctrl.params.acceptance_reserve + 3e-4   # the hand-off is reached, the solve is not
    try:
        for _ in range(20):      # a host stall before the hand-off makes a try not count
            ctrl.reset()
            n = len(loaded)
            r1 = ctrl.step(10.0, 0.2, 25.0, lift, budget)
            if r1.reason is FallbackReason.LATE and len(loaded) == n + 1:
                break
        assert r1.reason is FallbackReason.LATE and len(loaded) == n + 1 and r1.law == 'guidance'
        wait_until_idle(ctrl, 10.0)
        r2 = ctrl.step(10.0, 0.2, 25.0, lift, BUDGET)
        assert r2.law == 'mpc', r2.reason
        assert len(loaded) == n + 2 and not np.array_equal(loaded[-1].guess_controls,
                                                           np.zeros(ctrl.intervals))
    finally:
        ctrl.close()


@pytest.mark.parametrize('native', [True, False])
def test_an_answer_that_ended_after_the_deadline_is_late_when_a_stalled_caller_finds_it(
        native, monkeypatch):
    job_class = _NativeJob if native else _Job
    real_wait = job_class.wait

    def stalled_wait(job, timeout, spin=0.0):
        time.sleep(max(0.0, timeout) + 0.03)   # the caller's thread stalls past the
        return real_wait(job, 0.0, 0.0)        # deadline; the solve ends meanwhile

    monkeypatch.setattr(job_class, 'wait', stalled_wait)
    ctrl = MpcController(replace(MpcParams(), native_handoff=native), KITE, L0, DELTA)
    assert ctrl.handoff == ('native' if native else 'python')
    ocp, loaded = ctrl.ocp, []
    real_load = ocp.load
    ocp.load = lambda request: (loaded.append(request), real_load(request))
    lift = KITE.lift_force(25.0)
    try:
        for _ in range(20):      # a host stall before the hand-off makes a try not count
            ctrl.reset()
            n = len(loaded)
            r = ctrl.step(10.0, 0.2, 25.0, lift, ctrl.params.acceptance_reserve + 3e-4)
            if len(loaded) == n + 1:
                break
        assert len(loaded) == n + 1 and ctrl._job.finished       # seen after it ended
        assert r.reason is FallbackReason.LATE and r.law == 'guidance'
    finally:
        ctrl.close()


def _degraded_flies(prm):
    """Build a controller with the native hand-off asked for; return its degraded items."""
    ctrl = MpcController(prm, KITE, L0, DELTA)
    try:
        assert ctrl.handoff == 'python'   # the portable worker took over
        assert ctrl.step(10.0, 0.2, 25.0, KITE.lift_force(25.0), BUDGET).law == 'mpc'
        return [d for d in ctrl.degraded if d.parameter == 'mpc.native_handoff']
    finally:
        ctrl.close()


def test_without_a_compiler_the_native_hand_off_degrades_and_names_its_parameter(tmp_path):
    prm = replace(MpcParams(), intervals=5, native_handoff=True, jit_compiler='no-such-cc',
                  cache_dir=str(tmp_path))
    (item,) = _degraded_flies(prm)
    assert 'no-such-cc' in item.reason and 'native_handoff false' in item.reason


def test_without_its_source_the_native_hand_off_degrades(tmp_path, monkeypatch):
    from kite_mpc import handoff
    monkeypatch.setattr(handoff, 'SOURCE', tmp_path / 'missing' / 'handoff.cpp')
    prm = replace(MpcParams(), intervals=5, native_handoff=True, cache_dir=str(tmp_path))
    (item,) = _degraded_flies(prm)
    assert 'handoff.cpp' in item.reason


def test_with_a_casadi_it_does_not_know_the_native_hand_off_degrades(tmp_path, monkeypatch):
    from kite_mpc import casadi_internals
    monkeypatch.setattr(casadi_internals, 'EVAL_SYMBOL', '_ZN6casadi_no_such_symbolEPv')
    prm = replace(MpcParams(), intervals=5, native_handoff=True, cache_dir=str(tmp_path))
    (item,) = _degraded_flies(prm)
    assert 'not found in libcasadi' in item.reason


def test_the_shipped_source_of_the_native_hand_off_is_installed():
    from kite_mpc import handoff
    assert handoff.SOURCE.is_file(), f'{handoff.SOURCE} is not installed'


@pytest.mark.wallclock     # a host stall can make an arm miss the spinning window
@pytest.mark.parametrize('wake_ahead', [True, False])
def test_periodic_arms_find_the_worker_awake_without_a_wake_system_call(jobs, cache,
                                                                        wake_ahead):
    # the caller's steps come every 30 ms (a node's timer): from the third on, the worker
    # is spinning when the step arms it, and the arm and submit make no futex wake; when
    # the steps stop, the worker sleeps again (one spin of arm_spin, then nothing).
    # Without wake_ahead every arm has to wake it.
    h, data = handoff_for(jobs, cache, 'kite_test_sleep', seconds=0.001, arm_spin=0.008,
                          wake_ahead=wake_ahead)
    period, free, late = 0.03, [], []
    try:
        t = time.perf_counter()
        for k in range(8):
            t += period
            time.sleep(max(0.0, t - time.perf_counter()))
            late.append(round((time.perf_counter() - t) * 1e3, 2))    # [ms] for the message
            before = h.wakes
            assert h.arm()
            assert h.submit()
            free.append(h.wakes == before)
            assert h.wait(1.0, 0.002)
        assert free[:2] == [False, False]            # no interval known yet: woken
        if wake_ahead:
            assert sum(free[2:]) >= 3, (free, late)  # a host stall can spoil one or two
        else:
            assert not any(free), (free, late)
        time.sleep(0.05)                              # past the next window: asleep again
        cpu = time.process_time()
        time.sleep(0.2)
        assert time.process_time() - cpu < 0.02
    finally:
        h.stop()


def test_no_job_is_lost_whatever_the_arms_timing(jobs, cache):
    # the worker sleeps, sleeps with a timeout (self-arming), spins early or armed: a
    # submit at any moment of that must run the job (a lost wake-up would time out)
    h, data = handoff_for(jobs, cache, 'kite_test_sleep', seconds=0.0, arm_spin=0.002)
    rng = np.random.default_rng(7)
    try:
        for k in range(1500):
            time.sleep(float(rng.choice([0.0, 1e-4, 5e-4, 1e-3, 2e-3, 3e-3])))
            if rng.random() < 0.8:
                h.arm()
                if rng.random() < 0.5:
                    time.sleep(float(rng.uniform(0.0, 3e-3)))
            assert h.submit(), k
            assert h.wait(0.5, float(rng.choice([0.0, 1e-3]))), k
        assert data[1] == 1500.0
    finally:
        h.stop()
