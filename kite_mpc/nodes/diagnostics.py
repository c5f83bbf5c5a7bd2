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
Health reporting shared by the nodes: /diagnostics messages, counters, throttled logs.

Each node publishes one ``diagnostic_msgs/DiagnosticStatus`` named ``<node name>: <check>``
per ``diagnostics.period`` on ``/diagnostics`` (absolute: ROS tools such as
rqt_runtime_monitor and diagnostic_aggregator listen there). Values are key/value
strings; counters are totals since the node started, ``*_window`` values cover the last
period.
"""

from collections import Counter
import math
import threading
import time
from typing import Dict, Mapping

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

#: levels as ints (DiagnosticStatus stores them as one byte).
OK, WARN, ERROR, STALE = (DiagnosticStatus.OK[0], DiagnosticStatus.WARN[0],
                          DiagnosticStatus.ERROR[0], DiagnosticStatus.STALE[0])


def _fmt(value) -> str:
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)


def status(name: str, level: int, message: str, values: Mapping[str, object]) -> DiagnosticStatus:
    """Return a DiagnosticStatus with the values as key/value strings (sorted by key)."""
    return DiagnosticStatus(level=bytes([level]), name=name, message=message,
                            hardware_id='kite_mpc',
                            values=[KeyValue(key=k, value=_fmt(values[k])) for k in values])


def array(stamp, statuses) -> DiagnosticArray:
    """Return a DiagnosticArray of ``statuses`` stamped ``stamp``."""
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = list(statuses)
    return msg


def values_of(status_msg: DiagnosticStatus) -> Dict[str, str]:
    """Return the key/value pairs of a DiagnosticStatus as a dict (for readers and tests)."""
    return {kv.key: kv.value for kv in status_msg.values}


class Window:
    """Running count, mean, RMS and maximum of a value since the last reset."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        """Start a new window."""
        self.count, self.total, self.squares, self.peak = 0, 0.0, 0.0, -math.inf

    def add(self, x: float) -> None:
        """Add one sample."""
        self.count += 1
        self.total += x
        self.squares += x * x
        self.peak = max(self.peak, x)

    @property
    def mean(self) -> float:
        """Return the average of the samples (nan if empty)."""
        return self.total / self.count if self.count else math.nan

    @property
    def rms(self) -> float:
        """Return the root mean square (nan if empty)."""
        return math.sqrt(self.squares / self.count) if self.count else math.nan

    @property
    def max(self) -> float:
        """Return the largest sample (nan if empty)."""
        return self.peak if self.count else math.nan


class InputHealth:
    """Counts of accepted and rejected messages of one topic, with throttled log lines."""

    def __init__(self, logger, topic: str, log_period: float = 5.0,
                 what: str = 'rejected a {topic} message'):
        self._logger = logger
        self.topic = topic
        self._what = what.format(topic=topic)
        self.accepted = 0
        self.rejected = Counter()            # reason code -> count
        self._log_period = log_period         # [s]
        self._last_log: Dict[str, float] = {}
        self._suppressed = Counter()
        self._lock = threading.Lock()

    def reject(self, code: str, detail: str) -> None:
        """Count a rejected message; log it at most once per period and reason."""
        with self._lock:
            self.rejected[code] += 1
            now = time.monotonic()
            last = self._last_log.get(code)
            if last is not None and now - last < self._log_period:
                self._suppressed[code] += 1
                return
            self._last_log[code] = now
            more = self._suppressed.pop(code, 0)
        tail = f' ({more} more since the last report)' if more else ''
        self._logger.warning(f'{self._what} ({code}): {detail}{tail}')

    def values(self) -> Dict[str, object]:
        """Return the counters as diagnostic values."""
        out: Dict[str, object] = {f'{self.topic}_accepted': self.accepted,
                                  f'{self.topic}_rejected': sum(self.rejected.values())}
        for code in sorted(self.rejected):
            out[f'{self.topic}_rejected_{code}'] = self.rejected[code]
        return out


def monitor_values(controller) -> Dict[str, object]:
    """Return the model-mismatch monitor's state and counts (kite_mpc.monitor) as values."""
    monitor = getattr(controller, 'monitor', None)
    return monitor.values() if monitor is not None else {'monitor_state': 'none'}
