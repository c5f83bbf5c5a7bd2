#!/usr/bin/env python3
# Copyright 2026 kite_mpc developers
# SPDX-License-Identifier: Apache-2.0
"""
Print the parameter table (docs/parameters.md) from the one declaration table and the shipped YAML.

    python scripts/parameter_table.py          # print the Markdown table
    python scripts/parameter_table.py --write  # regenerate docs/parameters.md
test/test_readme.py checks that docs/parameters.md holds exactly this output.
"""

from pathlib import Path
import sys

ROOT = Path(__file__).resolve().parents[1]


def _range(spec):
    if spec.choices:
        return ' \\| '.join(spec.choices)
    if spec.low is None and spec.high is None:
        return ''
    return f'[{spec.low:.6g}, {spec.high:.6g}]'


def _value(value):
    if isinstance(value, float):
        return f'{value:.6g}'
    if isinstance(value, str):
        return f"'{value}'"
    return str(value).lower() if isinstance(value, bool) else str(value)


def table() -> str:
    """Return the Markdown table of every ROS parameter."""
    sys.path.insert(0, str(ROOT))
    from kite_mpc.evaluation.headless import FLOWN, headless
    from kite_mpc.nodes.parameter_table import SPECS
    from kite_mpc.nodes.parameters import load_yaml_values
    values = load_yaml_values(str(ROOT / 'config' / 'kite_mpc.yaml'))
    lines = ['| parameter | default | unit | range | run-time change | headless | meaning |',
             '|---|---|---|---|---|---|---|']
    for spec in SPECS:
        meaning = spec.description.replace('|', '\\|')
        kind, how = headless(spec.name)
        flown = 'yes' if kind == FLOWN else f'{kind}: {how}'
        lines.append(f'| `{spec.name}` | {_value(values[spec.name])} | {spec.unit} | '
                     f'{_range(spec)} | {spec.change} | {flown} | {meaning} |')
    return '\n'.join(lines) + '\n'


def write() -> None:
    """Replace the table in docs/parameters.md by the current one."""
    doc = ROOT / 'docs' / 'parameters.md'
    text = doc.read_text(encoding='utf-8')
    head = text[:text.index('| parameter | default |')]
    doc.write_text(head + table(), encoding='utf-8')


if __name__ == '__main__':
    if sys.argv[1:] == ['--write']:
        write()
    else:
        sys.stdout.write(table())
