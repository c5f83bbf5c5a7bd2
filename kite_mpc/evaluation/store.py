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
The result store of a campaign: one JSON line per finished run, appended and fsync'd.

Why JSON lines (``runs.jsonl``) and not CSV or Parquet:

* a row is written by one ``write(2)`` of one line to a file opened ``O_APPEND``, then
  ``fsync``: a run that finished is on disk before the next one is recorded, and a crash
  can at worst leave a torn last line, which :meth:`Store.load` drops (and truncates);
* a row is self-describing (the overlay, the metrics and the error are nested objects),
  so new metrics or parameters never change a header that older rows were written with;
* floats are written with ``repr`` and read back bit for bit (NaN and inf as ``null``);
* Parquet needs pyarrow (not a dependency) and cannot be appended row by row; CSV needs a
  fixed set of columns and quoting of the nested parts.

The last row of a key wins (a run retried with ``--retry-errors`` supersedes its error).
Beside the store, OUT holds the campaign's plan (:data:`PLAN_FILE`); what both the campaign
and its report read from the rows (:func:`best_lookahead`) is here, below them both.
"""

import json
import math
import os
from pathlib import Path

import numpy as np

#: the store's file name inside the campaign's output folder
STORE_FILE = 'runs.jsonl'
#: the campaign description written into OUT (the plan a restart must match)
PLAN_FILE = 'campaign.json'


def clean(value):
    """Return ``value`` as plain JSON types: numpy scalars to Python, NaN and inf to None."""
    if isinstance(value, dict):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    return value


def dumps(value):
    """Return the canonical JSON text of ``value`` (sorted keys, exact floats, no NaN)."""
    return json.dumps(clean(value), sort_keys=True, separators=(',', ':'), allow_nan=False)


class Store:
    """The rows of one output folder (``OUT/runs.jsonl``)."""

    def __init__(self, folder):
        """Use ``folder`` (created by :meth:`open`, not here)."""
        self.path = Path(folder) / STORE_FILE
        self._fd = None
        self.torn = 0        # torn (unreadable) lines dropped by the last load

    def load(self):
        """
        Return {key: row} of the rows on disk (the last row of a key wins).

        A torn last line (a crash during its write) is dropped and cut off the file, so
        the next append starts on a line of its own; an unreadable line elsewhere is
        counted in ``torn`` and skipped.
        """
        rows = {}
        self.torn = 0
        if not self.path.is_file():
            return rows
        data = self.path.read_bytes()
        good_end = 0
        pos = 0
        while pos < len(data):
            end = data.find(b'\n', pos)
            if end < 0:              # no newline: the write of this line never completed
                self.torn += 1
                break
            line = data[pos:end]
            try:
                row = json.loads(line)
                rows[row['key']] = row
            except (ValueError, KeyError, TypeError):
                self.torn += 1
            pos = end + 1
            good_end = pos
        if good_end < len(data):
            with open(self.path, 'r+b') as handle:
                handle.truncate(good_end)
                handle.flush()
                os.fsync(handle.fileno())
        return rows

    def open(self):
        """Create the folder and open the file for appending."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def append(self, row):
        """Write ``row`` (a dict with 'key') as one line, then fsync: on disk when it returns."""
        line = (dumps(row) + '\n').encode()
        if self._fd is None:
            self.open()
        written = os.write(self._fd, line)
        while written < len(line):        # a regular file takes it whole; be exact anyway
            written += os.write(self._fd, line[written:])
        os.fsync(self._fd)

    def close(self):
        """Close the file."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def metric(row, name, group='metrics'):
    """Return the float ``row[group][name]``, NaN where it is missing or None."""
    value = (row.get(group) or {}).get(name)
    return math.nan if value is None else float(value)


def best_lookahead(sweep_rows):
    """
    Return the best L0 of K_GL from {L0: [store rows over the seeds]}.

    The lowest mean steady-state RMS d among the L0 that capture on every seed (as
    ``evaluate --l0-sweep``, kite_mpc.evaluation.tuned); the smallest L0 of the sweep
    when none does.
    """
    def score(l0):
        rows = sweep_rows[l0]
        d = [(r.get('metrics') or {}).get('steady_rms_d') for r in rows]
        if not rows or any(r.get('status') != 'ok' for r in rows) or any(
                x is None or not math.isfinite(x) for x in d):
            return math.inf
        return float(np.mean(d))
    return min(sorted(sweep_rows), key=score)
