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


"""The README stays true: parameters, executables and topics it lists are the real ones."""

import importlib.util
from importlib import metadata
from pathlib import Path
import re

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / 'README.md').read_text(encoding='utf-8')


def _parameter_table():
    spec = importlib.util.spec_from_file_location('parameter_table',
                                                  ROOT / 'scripts' / 'parameter_table.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.table()


def test_parameter_table_is_the_declared_one():
    # regenerate with: python scripts/parameter_table.py --write
    doc = (ROOT / 'docs' / 'parameters.md').read_text(encoding='utf-8')
    assert doc.endswith(_parameter_table())
    assert '[docs/parameters.md](docs/parameters.md)' in README


def test_readme_lists_every_executable():
    eps = metadata.distribution('kite_mpc').entry_points
    for name in (ep.name for ep in eps if ep.group == 'console_scripts'):
        assert f'| `{name}` |' in README, name


def test_readme_lists_every_topic_the_nodes_use():
    topics = set()
    for source in (ROOT / 'kite_mpc' / 'nodes').glob('*.py'):
        text = source.read_text(encoding='utf-8')
        topics |= set(re.findall(r"create_(?:publisher|subscription)\(\s*[\w.]+,\s*'([^']+)'",
                                 text))
    assert {'roll_cmd', 'kite_state', 'guidance', '/diagnostics'} <= topics
    for topic in topics:
        assert f'| `{topic}` |' in README, topic


def test_readme_commands_exist():
    for command in ('./scripts/simulate.sh', './scripts/test.sh'):
        assert command in README
        assert (ROOT / command).is_file()
    assert './scripts/test.sh' in (ROOT / '.ci' / 'run').read_text()


def test_readme_is_the_users_document_not_a_record():
    # at most 350 lines (issue 37): measurement detail goes to docs/, history to CHANGELOG.md;
    # the new-kite workflow has its section and page
    assert len(README.splitlines()) <= 350
    assert '## A new kite' in README and '(docs/new-kite.md)' in README
    assert (ROOT / 'docs' / 'new-kite.md').is_file()
