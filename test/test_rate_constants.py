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
No test bound asks for more than the configured rates can deliver (issue 41).

A count bound written for a rate the package does not run at fails on every lost sample
(``len(stamps) > 0.8 * WINDOW * 50.0`` with kite_state at 40 Hz asked for all 400 of a
10 s window). So the test files' rates and periods come from the parameters
(config/kite_mpc.yaml, the one source of defaults): this scans every test file's source
(ast, no ROS) and fails on

* a numeric literal >= 2 multiplied with a duration (a name such as WINDOW, DWELL,
  DURATION, seconds, or a difference of times): a rate in Hz written out;
* a division of a duration by a literal below 1: a period in seconds written out;
* a module constant set to a literal whose comment names a parameter of the table as
  shipped (``RATE = 40.0   # [Hz] steering.rate (shipped)``) and differs from its
  shipped default (a test's own setting, ``DIAG_PERIOD = 0.25  # diagnostics.period of
  the process under test``, is its own).

A test's own feeder rate is a name of its own (``FEED_PERIOD``), not a literal inside a
bound.
"""

import ast
from pathlib import Path
import re

import pytest

from kite_mpc.nodes import parameters as params
from kite_mpc.nodes.parameter_table import SPEC_BY_NAME

TEST_DIR = Path(__file__).resolve().parent
SHIPPED = params.load_yaml_values(params.default_params_file())
#: names that stand for a duration [s]
DURATION = re.compile(r'WINDOW|DURATION|DWELL|FLIGHT|SECONDS|window|duration|seconds|elapsed')
#: a parameter name in a comment (section.name)
PARAMETER = re.compile(r'\b([a-z_]+\.[a-z_]+)\b')


def _number(node):
    return (isinstance(node, ast.Constant) and isinstance(node.value, (int, float))
            and not isinstance(node.value, bool))


def _is_duration(node):
    if isinstance(node, ast.Name):
        return bool(DURATION.search(node.id))
    if isinstance(node, ast.Attribute):
        return bool(DURATION.search(node.attr))
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Sub):   # t[-1] - t[0]
        return isinstance(node.left, ast.Subscript) or _is_duration(node.left)
    return False


def _factors(node):
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mult):
        return _factors(node.left) + _factors(node.right)
    return [node]


def _shipped_rates():
    """Return {parameter: its shipped value} of every rate [Hz] and period [s] parameter."""
    return {name: SHIPPED[name] for name, spec in SPEC_BY_NAME.items()
            if (spec.unit == 'Hz' or spec.unit == 's' and name.endswith('period'))
            and isinstance(SHIPPED.get(name), float)}


def _hint(value, unit):
    """Return which shipped parameters have ``value`` (in Hz or s), for the message."""
    rates = _shipped_rates()
    same = [n for n, v in rates.items() if SPEC_BY_NAME[n].unit == unit and v == value]
    inverse = [n for n, v in rates.items()
               if SPEC_BY_NAME[n].unit != unit and v > 0.0 and abs(1.0 / v - value) < 1e-9]
    names = same + [f'1 / {n}' for n in inverse]
    return f"shipped: {', '.join(names)}" if names else 'no shipped parameter has this value'


def scan(source, filename='<source>'):
    """Return one line per hard-coded rate or period in ``source`` (a test file's text)."""
    found = []
    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mult):
            factors = _factors(node)
            if any(_is_duration(f) for f in factors):
                for f in factors:
                    if _number(f) and f.value >= 2:
                        found.append(f'{filename}:{node.lineno}: rate {f.value!r} Hz written '
                                     f'out in {ast.get_source_segment(source, node)!r} '
                                     f"({_hint(float(f.value), 'Hz')})")
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div) \
                and _number(node.right) and 0.0 < node.right.value < 1.0 \
                and _is_duration(node.left):
            found.append(f'{filename}:{node.lineno}: period {node.right.value!r} s written out '
                         f'in {ast.get_source_segment(source, node)!r} '
                         f"({_hint(float(node.right.value), 's')})")
    lines = source.splitlines()
    for node in ast.parse(source, filename).body:
        if isinstance(node, ast.Assign) and _number(node.value):
            comment = lines[node.lineno - 1].partition('#')[2]
            if 'shipped' not in comment:     # else the test's own setting of it
                continue
            for name in PARAMETER.findall(comment):
                if name in SPEC_BY_NAME and SHIPPED.get(name) != node.value.value:
                    found.append(f'{filename}:{node.lineno}: {node.value.value!r} for {name}, '
                                 f'shipped {SHIPPED.get(name)!r}')
    return found


def test_no_test_file_writes_out_a_rate_or_a_period_in_a_bound():
    found = [line for path in sorted(TEST_DIR.glob('*.py'))
             for line in scan(path.read_text(), path.name)]
    assert not found, 'take these from the parameters (loop_checks.STATE_RATE, DELTA, ' \
                      'SHIPPED[...]):\n' + '\n'.join(found)


@pytest.mark.parametrize('source, flagged', [
    # the bound of issue 41 (test_nodes_estimator.py before the fix): 50 Hz, shipped 40 Hz
    ('assert len(stamps) > 0.8 * WINDOW * 50.0', 'rate 50.0 Hz'),
    ('ok = len(recent) < 0.8 * CAPTURE_DWELL * 20', 'rate 20 Hz'),
    ("assert summary['ticks'] == round(CORE_DURATION / 0.05)", 'period 0.05 s'),
    ('assert abs(len(rows) - (ticks[-1] - ticks[0]) / 0.05) <= 1', 'period 0.05 s'),
    ('RATE = 50.0            # [Hz] steering.rate (shipped)', 'for steering.rate'),
    # derived from the parameters, or no duration in the product: nothing to say
    ("assert len(d) > 0.8 * WINDOW * SHIPPED['plant.publish_rate']", None),
    ('assert len(rows) == 2 * 6', None),
    ('assert len(out) == 6 * 0.5 * RATE', None),
    ('RATE = 40.0            # [Hz] steering.rate (shipped)', None),
    ('FEED_PERIOD = 0.1    # [s] the test feeds states at 10 Hz', None),
    ('DIAG_PERIOD = 0.25   # [s] diagnostics.period of the process under test', None),
])
def test_the_scan_flags_written_out_rates_and_passes_derived_ones(source, flagged):
    found = scan(source)
    if flagged is None:
        assert found == [], found
    else:
        assert len(found) == 1 and flagged in found[0], found


def test_the_shipped_rates_the_scan_names_are_the_yaml_s():
    assert SHIPPED['plant.publish_rate'] == 40.0 and 'plant.publish_rate' in _shipped_rates()
    assert "shipped: plant.publish_rate" in _hint(40.0, 'Hz')
    assert '1 / mpc.sample_period' in _hint(20.0, 'Hz')
    assert 'no shipped parameter' in _hint(50.0, 'Hz')


def test_sample_counts_are_judged_against_what_the_probe_received():
    import loop_checks as checks
    rate = checks.STATE_RATE
    checks.check_samples(399, 400, 10.0)       # one state lost: the bound of issue 41 failed
    checks.check_samples(320, 330, 10.0)       # a stall of the probe: it received fewer
    for count, received, rate_, words in ((380, 400, rate, 'missing'),
                                          (150, 150, rate, 'too few'),
                                          (400, 400, rate / 2.0, 'more than the configured')):
        with pytest.raises(AssertionError, match=words):
            checks.check_samples(count, received, 10.0, rate_)
