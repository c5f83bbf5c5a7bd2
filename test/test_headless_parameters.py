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
No node parameter that changes the command is silently ignored headless (issue 39 item 1).

Each parameter of the one table is classified in kite_mpc.evaluation.headless; here the
classes are checked against the builders themselves: a value changed within its range
must change the Setup ``evaluate`` flies for a *flown* parameter, and must not for the
others (else it is flown and the table says otherwise); a *refused* one set in a file
makes ``load_setup`` (so ``evaluate``) fail naming it.
"""

from unittest import mock

from kite_mpc.evaluation import headless
from kite_mpc.evaluation import scenarios as sc
from kite_mpc.nodes import parameters as params
from kite_mpc.nodes.parameter_checks import ParameterError
from kite_mpc.nodes.parameter_table import SPECS
import pytest

SHIPPED = params.load_yaml_values(params.default_params_file())


def _candidates(spec, value):
    """Return values in the spec's range other than ``value`` (a few, nearest first)."""
    if spec.kind is bool:
        return [not value]
    if spec.kind is str:
        return [c for c in spec.choices if c != value] or [value + 'x']
    low = -1e9 if spec.low is None else spec.low
    high = 1e9 if spec.high is None else spec.high
    out = []
    for c in (value * 1.1 if value else 0.01, value * 0.9, value + 1, value - 1, low, high):
        c = int(c) if spec.kind is int else float(c)
        if low <= c <= high and c != value and c not in out:
            out.append(c)
    return out


def _setup(values):
    """Return the Setup load_setup builds from these layered values (no file, no refusal)."""
    with mock.patch.object(params, 'load_layered', lambda *a, **k: dict(values)), \
            mock.patch.object(headless, 'refused', lambda *a: []):
        return sc.load_setup()


def _changes_the_setup(spec):
    """Return True if some in-range value of ``spec`` changes the Setup, else False."""
    reference = _setup(SHIPPED)
    for value in _candidates(spec, SHIPPED[spec.name])[:4]:
        values = dict(SHIPPED, **{spec.name: value})
        try:
            setup = _setup(values)
        except ValueError:         # inconsistent with the rest (a budget above delta, ...)
            continue
        if setup != reference:
            return True
    return False


def test_every_parameter_is_classified_as_the_builders_use_it():
    wrong = []
    for spec in SPECS:
        if spec.name not in SHIPPED:
            continue
        kind, _how = headless.headless(spec.name)
        if _changes_the_setup(spec) != (kind == headless.FLOWN):
            wrong.append(f'{spec.name}: classified {kind!r}')
    assert not wrong, 'the headless table disagrees with the builders: ' + ', '.join(wrong)


def test_every_refused_or_off_loop_name_is_a_parameter():
    names = {spec.name for spec in SPECS}
    listed = set(headless.REFUSED_REASONS) | set(headless.OFF_LOOP_REASONS)
    assert listed <= names, listed - names
    assert all(any(n.startswith(p) for n in names) for p in headless.OFF_LOOP_GROUPS)


@pytest.mark.parametrize('name', sorted(headless.REFUSED_REASONS))
def test_evaluate_refuses_a_file_that_sets_a_parameter_it_does_not_fly(name, tmp_path):
    spec = next(s for s in SPECS if s.name == name)
    value = _candidates(spec, SHIPPED[name])[0]
    group, _, leaf = name.rpartition('.')
    text = repr(value).lower() if isinstance(value, bool) else repr(value)
    body = f'      {leaf}: {text}\n' if group else ''
    yaml = (f'/**:\n  ros__parameters:\n    {group}:\n{body}' if group
            else f'/**:\n  ros__parameters:\n    {name}: {text}\n')
    (tmp_path / 'p.yaml').write_text(yaml)
    with pytest.raises(ParameterError, match=f"'{name}'.*not flown headless"):
        sc.load_setup(str(tmp_path / 'p.yaml'))
    # the shipped value itself is no refusal (a dump of a node's parameters loads)
    shipped = repr(SHIPPED[name]).lower() if isinstance(SHIPPED[name], bool) \
        else repr(SHIPPED[name])
    (tmp_path / 'q.yaml').write_text(yaml.replace(text, shipped))
    sc.load_setup(str(tmp_path / 'q.yaml'))
