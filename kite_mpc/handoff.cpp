// Copyright 2026 kite_mpc developers
//
// Licensed under the Apache License, Version 2.0 (the "License");
// you may not use this file except in compliance with the License.
// You may obtain a copy of the License at
//
//     http://www.apache.org/licenses/LICENSE-2.0
//
// Unless required by applicable law or agreed to in writing, software
// distributed under the License is distributed on an "AS IS" BASIS,
// WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
// See the License for the specific language governing permissions and
// limitations under the License.

// Native hand-off of one solve to a worker thread (kite_mpc/handoff.py says why).
//
// One word of state, changed by compare-and-swap, and a futex on it for sleeping:
//
//   IDLE/DONE --arm--> ARMED --submit--> JOB --worker--> RUNNING --worker--> DONE
//   IDLE/DONE --submit--> JOB
//
// The worker thread (kite_handoff_serve, entered once through ctypes, so without the
// GIL) sleeps on the futex while IDLE or DONE, spins (yielding the CPU) for arm_spin
// seconds once ARMED and then sleeps again, and runs the job the moment it is JOB.
// The caller arms at the start of every step, and arms come periodically (the node's
// timer): while IDLE or DONE the worker also wakes by itself arm_spin / 2 before the
// next arm is due (the last arm + the mean interval between arms) and spins until
// arm_spin / 2 after it, once per interval (if wake_ahead).  An arm that finds it
// spinning costs no system call (a futex wake that has to wake a halted CPU takes
// 25-100 us here).
// The caller waits for DONE spinning (yielding) for up to `spin` seconds, then sleeps on
// the futex until its timeout.  Only one job is ever in flight: submit refuses while
// JOB or RUNNING.  A C++ exception out of the evaluation is caught and reported.

#include <atomic>
#include <climits>
#include <ctime>
#include <linux/futex.h>
#include <sched.h>
#include <sys/syscall.h>
#include <unistd.h>

namespace {

enum State : int { IDLE = 0, ARMED = 1, JOB = 2, RUNNING = 3, DONE = 4, STOP = 5 };

typedef void (*eval_t)(void *);

struct Handoff {
  std::atomic<int> state;
  std::atomic<int> sleepers;   // threads in (or entering) futex_wait: a wake is needed
  int error;            // the last job threw a C++ exception
  eval_t eval;          // e.g. casadi::_function_buffer_eval
  void *buffer;         // its argument (a casadi::FunctionBuffer)
  double arm_spin;      // [s] an armed worker spins this long, then sleeps
  int wake_ahead;       // wake by itself before the next periodic arm (1) or not (0)
  double start;         // [s] CLOCK_MONOTONIC when the last job started
  double end;           // [s] ... and when it ended
  std::atomic<double> last_arm;   // [s] when the caller last armed (0: never)
  std::atomic<double> period;     // [s] the mean interval between its arms (0: none yet)
  double early_for;     // the worker's: the last_arm it already woke up early after
  std::atomic<long> wakes;        // futex wake system calls made (for tests)
};

double now() {
  timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return static_cast<double>(t.tv_sec) + 1e-9 * static_cast<double>(t.tv_nsec);
}

// Sleep while the state is `value`, at most `timeout` [s] (forever if < 0).
void futex_wait(Handoff *h, int value, double timeout) {
  timespec ts;
  timespec *tsp = nullptr;
  if (timeout >= 0.0) {
    ts.tv_sec = static_cast<time_t>(timeout);
    ts.tv_nsec = static_cast<long>((timeout - static_cast<double>(ts.tv_sec)) * 1e9);
    tsp = &ts;
  }
  // announce the sleep before the last look at the state (both sequentially consistent):
  // a thread that changes the state either sees the sleeper and wakes it, or the sleeper
  // sees the new state and does not sleep
  h->sleepers.fetch_add(1);
  if (h->state.load() == value) {
    syscall(SYS_futex, reinterpret_cast<int *>(&h->state), FUTEX_WAIT_PRIVATE, value, tsp,
            nullptr, 0);
  }
  h->sleepers.fetch_sub(1);
}

// Wake the sleepers after a change of state; no system call when nobody sleeps (a
// futex wake costs 5-40 us on a virtual machine, more when it has to wake a CPU).
void futex_wake(Handoff *h) {
  if (h->sleepers.load() == 0) return;
  h->wakes.fetch_add(1);
  syscall(SYS_futex, reinterpret_cast<int *>(&h->state), FUTEX_WAKE_PRIVATE, INT_MAX,
          nullptr, nullptr, 0);
}

int load(const Handoff *h) { return h->state.load(std::memory_order_acquire); }

// While IDLE or DONE (state s): sleep until the next arm is due, then spin around it;
// forever if no arm is due or the worker already woke up early for this one.
void await_next_step(Handoff *h, int s) {
  const double last = h->last_arm.load();
  const double period = h->period.load();
  if (!h->wake_ahead || last <= 0.0 || period <= 0.0 || period > 10.0 ||
      h->early_for == last || h->arm_spin <= 0.0) {
    futex_wait(h, s, -1.0);
    return;
  }
  const double wake = last + period - 0.5 * h->arm_spin;
  const double left = wake - now();
  if (left > 0.0) {
    futex_wait(h, s, left);
    if (load(h) != s || now() < wake) return;   // woken by a change (or early): look again
  }
  h->early_for = last;
  const double end = wake + h->arm_spin;
  while (load(h) == s && now() < end) sched_yield();
}

}  // namespace

extern "C" {

long kite_handoff_size() { return static_cast<long>(sizeof(Handoff)); }

void kite_handoff_init(Handoff *h, eval_t eval, void *buffer, double arm_spin,
                       int wake_ahead) {
  h->state.store(IDLE);
  h->sleepers.store(0);
  h->error = 0;
  h->eval = eval;
  h->buffer = buffer;
  h->arm_spin = arm_spin;
  h->wake_ahead = wake_ahead;
  h->start = h->end = 0.0;
  h->last_arm.store(0.0);
  h->period.store(0.0);
  h->early_for = 0.0;
  h->wakes.store(0);
}

// The worker thread's body: returns once kite_handoff_stop was called.
int kite_handoff_serve(Handoff *h) {
  for (;;) {
    int s = load(h);
    if (s == STOP) return 0;
    if (s == JOB) {
      int expected = JOB;
      if (!h->state.compare_exchange_strong(expected, RUNNING)) continue;
      int error = 0;
      h->start = now();
      try {
        h->eval(h->buffer);
      } catch (...) {
        error = 1;
      }
      h->end = now();
      h->error = error;
      expected = RUNNING;   // (stop may have come meanwhile: then stay STOP)
      h->state.compare_exchange_strong(expected, DONE);
      futex_wake(h);
    } else if (s == ARMED) {
      const double end = now() + h->arm_spin;
      while (load(h) == ARMED && now() < end) sched_yield();
      if (load(h) == ARMED) futex_wait(h, ARMED, -1.0);
    } else if (s == IDLE || s == DONE) {
      await_next_step(h, s);
    }
  }
}

// Wake the worker so that it spins until the job comes; 1 if it is (now) armed.
int kite_handoff_arm(Handoff *h) {
  const double t = now();
  const double last = h->last_arm.exchange(t);
  const double interval = last > 0.0 ? t - last : 0.0, period = h->period.load();
  // the mean interval (a timer's period), forgetting within a few steps: one late tick
  // moves the prediction by a quarter of its lateness only
  h->period.store(period > 0.0 && interval > 0.0 && interval < 10.0
                  ? period + 0.25 * (interval - period) : interval);
  int s = load(h);
  if (s == ARMED) return 1;
  if ((s != IDLE && s != DONE) || !h->state.compare_exchange_strong(s, ARMED)) return 0;
  futex_wake(h);
  return 1;
}

// Start the job on the loaded buffers; 0 if one is in flight (or stopped).
int kite_handoff_submit(Handoff *h) {
  int s = load(h);
  if (s != IDLE && s != DONE && s != ARMED) return 0;
  if (!h->state.compare_exchange_strong(s, JOB)) return 0;
  futex_wake(h);
  return 1;
}

int kite_handoff_busy(Handoff *h) {
  const int s = load(h);
  return s == JOB || s == RUNNING;
}

// Wait up to `timeout` [s] for the job, spinning for the first `spin` [s]; 1 if done.
int kite_handoff_wait(Handoff *h, double timeout, double spin) {
  const double start = now();
  const double end = start + timeout;
  const double spin_end = start + (spin < timeout ? spin : timeout);
  int s;
  while ((s = load(h)) != DONE && (s == JOB || s == RUNNING) && now() < spin_end) {
    sched_yield();
  }
  for (;;) {
    if (s == DONE) return 1;
    if (s != JOB && s != RUNNING) return 0;
    const double left = end - now();
    if (left <= 0.0) return 0;
    futex_wait(h, s, left);
    s = load(h);
  }
}

int kite_handoff_state(Handoff *h) { return load(h); }
int kite_handoff_error(Handoff *h) { return h->error; }
double kite_handoff_start(Handoff *h) { return h->start; }
double kite_handoff_end(Handoff *h) { return h->end; }
long kite_handoff_wakes(Handoff *h) { return h->wakes.load(); }

void kite_handoff_stop(Handoff *h) {
  h->state.store(STOP);
  futex_wake(h);
}

}  // extern "C"
