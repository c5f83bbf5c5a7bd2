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
Campaigns on Dask (issue 24), with real processes: a scheduler and two workers started here.

One tiny campaign (paper plant, 6 s runs, 2 sampled kites, K_GL swept over two L0, the
strict MPC on top of the best): 6 runs. Its store from a LocalCluster of one worker is the
reference the scheduler run on two workers, the run with a worker killed and the
interrupted-and-resumed run must match metric for metric (deterministic budget mode).
"""

import json
import os
from pathlib import Path
import signal
import subprocess
import time

from ament_index_python.packages import get_package_prefix, get_package_share_directory
import pytest

from kite_mpc.evaluation import campaign as cp
from kite_mpc.evaluation.campaign.cluster import free_port, start_processes, stop_processes
from kite_mpc.evaluation.store import Store

EVALUATE = Path(get_package_prefix('kite_mpc')) / 'lib' / 'kite_mpc' / 'evaluate'

TINY = """\
name: tiny
scenarios: [eight_paper]
controllers: [guidance, mpc_strict]
l0_sweep: [6.0, 20.0]
seeds: [1]
duration: 6.0
settle: 2.0
cases: 2
seed: 3
parameters:
  kite.mass: [15.0, 30.0]
"""
RUNS = 2 * (2 + 1)      # cases x (L0 sweep + the MPC at the best L0)


def _default_sigint():
    # a suite started in the background of a non-interactive shell ignores SIGINT, and an
    # ignored SIGINT is inherited through exec: Python then installs no Ctrl-C handler
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _evaluate(args, cwd, **kw):
    return subprocess.run([str(EVALUATE)] + [str(a) for a in args], cwd=cwd,
                          capture_output=True, text=True, timeout=180, **kw)


def _rows(out):
    lines = (Path(out) / 'runs.jsonl').read_text().splitlines()
    return [json.loads(line) for line in lines]


def _metrics(out):
    rows = _rows(out)
    return {r['key']: (r['status'], r['metrics']) for r in rows}


@pytest.fixture(scope='module')
def tiny(tmp_path_factory):
    folder = tmp_path_factory.mktemp('campaign')
    (folder / 'tiny.yaml').write_text(TINY)
    return folder


@pytest.fixture(scope='module')
def reference(tiny):
    """Run the campaign on a LocalCluster of one process: (out folder, metrics by key)."""
    out = tiny / 'local'
    r = _evaluate(['campaign', 'tiny.yaml', '--out', out, '--workers', 1, '--no-progress'],
                  tiny)
    assert r.returncode == 0, r.stderr
    assert f'{RUNS} runs; 0 already in the store' in r.stdout
    metrics = _metrics(out)
    assert len(metrics) == RUNS and len(_rows(out)) == RUNS
    assert all(s == 'ok' for s, _ in metrics.values()), r.stdout
    return out, metrics


@pytest.fixture(scope='module')
def cluster(tiny):
    """Start a real `dask scheduler` and two `dask worker` processes (no nanny) on 127.0.0.1."""
    address, procs = start_processes(2, tiny)
    try:
        yield address, procs
    finally:
        stop_processes(procs)


def test_scheduler_run_equals_the_local_run_and_runs_the_installed_package(
        tiny, reference, cluster):
    address, _ = cluster
    out = tiny / 'remote'
    r = _evaluate(['campaign', 'tiny.yaml', '--out', out, '--scheduler', address,
                   '--no-progress', '--save-runs'], tiny)
    assert r.returncode == 0, r.stderr
    assert f'on the scheduler {address}' in r.stdout
    assert _metrics(out) == reference[1]          # bit for bit: floats read back exactly
    # --save-runs: the per-tick file of every run, written by the client from the row
    from kite_mpc.evaluation import metrics as mt
    for key, (_, m) in reference[1].items():
        tr = mt.read_csv(out / 'runs' / f'{key}.csv')
        assert len(tr) == m['ticks']
    import kite_mpc
    installed = str(Path(kite_mpc.__file__).resolve().parent)
    workers = {(w['pid'], w['package']) for w in (row['worker'] for row in _rows(out))}
    assert {p for _, p in workers} == {installed}       # the install space, not the sources
    assert len(workers) == 2                             # both workers ran some
    assert (out / 'report.md').is_file() and (out / 'ratio_distribution.png').is_file()


def test_the_campaign_benchmark_prints_its_configurations_side_by_side(cluster, capsys):
    import campaign as bench        # benchmarks/campaign.py (conftest puts it on the path)
    address, _ = cluster
    code = bench.main(['--cases', '2', '--duration', '1', '--controllers', 'guidance',
                       '--scheduler', address, '--local', '1'])
    out = capsys.readouterr().out
    for label in ('local, 1 worker', 'scheduler, 2 workers'):
        row = next(line for line in out.splitlines() if line.startswith(label))
        assert len(row.split()) >= 9, row
    assert 'metrics identical in every store: yes' in out
    assert code in (0, 1)     # 1 s runs: the 5 % bound is not judged on these


def test_a_killed_worker_loses_nothing_and_changes_nothing(tiny, reference, cluster):
    address, procs = cluster
    out = tiny / 'killed'
    job = subprocess.Popen([str(EVALUATE), 'campaign', 'tiny.yaml', '--out', str(out),
                            '--scheduler', address, '--no-progress'], cwd=tiny,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    store = out / 'runs.jsonl'
    end = time.monotonic() + 120
    while time.monotonic() < end and job.poll() is None and not (
            store.is_file() and store.read_text().count('\n') >= 1):
        time.sleep(0.05)
    victim = procs[1]
    os.kill(victim.pid, signal.SIGKILL)          # one of the two workers, mid-campaign
    victim.wait(timeout=10)
    stdout, stderr = job.communicate(timeout=180)
    assert job.returncode == 0, stderr
    rows = _rows(out)
    assert sorted(r['key'] for r in rows) == sorted(reference[1])   # each run once
    assert _metrics(out) == reference[1]
    done_by_victim = [r for r in rows if r['worker']['pid'] == victim.pid]
    assert len(done_by_victim) < RUNS, 'the killed worker cannot have run everything'


def test_an_interrupted_campaign_resumes_without_running_again(tiny, reference):
    out = tiny / 'interrupted'
    job = subprocess.Popen([str(EVALUATE), 'campaign', 'tiny.yaml', '--out', str(out),
                            '--workers', '1', '--no-progress'], cwd=tiny,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           start_new_session=True, preexec_fn=_default_sigint)
    store = out / 'runs.jsonl'
    end = time.monotonic() + 120
    while time.monotonic() < end and not (store.is_file()
                                          and store.read_text().count('\n') >= 2):
        time.sleep(0.05)
    os.killpg(job.pid, signal.SIGINT)     # Ctrl-C: the client and its worker processes
    _, stderr = job.communicate(timeout=60)
    assert job.returncode == 130, stderr
    first = Store(out).load()
    assert 2 <= len(first) < RUNS, 'interrupted halfway'
    assert f'interrupted: {len(first)} of {RUNS} runs in the store; start it again with ' \
           f'the same --out' in stderr
    assert 'Traceback' not in stderr      # the workers leave the Ctrl-C to the client
    r = _evaluate(['campaign', 'tiny.yaml', '--out', out, '--workers', 1, '--no-progress'],
                  tiny)
    assert r.returncode == 0, r.stderr
    assert f'{RUNS} runs; {len(first)} already in the store (skipped), ' \
           f'{RUNS - len(first)} run now' in r.stdout
    rows = _rows(out)
    assert len(rows) == RUNS                      # nothing run twice
    assert _metrics(out) == reference[1]
    # the report is remade from the store alone, without running anything
    (out / 'report.md').unlink()
    from kite_mpc.evaluation import report
    assert report.main_report([str(out)]) == 0
    assert 'steady d ratio' in (out / 'report.md').read_text()
    assert len(_rows(out)) == RUNS


def test_a_run_that_raises_is_recorded_and_the_campaign_goes_on(tiny, cluster):
    # a path of 69 deg height around a low centre leaves the kite's domain in some cases
    address, _ = cluster
    (tiny / 'errors.yaml').write_text(
        'scenarios: [eight_paper]\ncontrollers: [guidance, mpc_strict]\nduration: 2.0\n'
        'mode: wall_clock\ncases: 4\nseed: 1\nset: {path.height: 1.2}\n'
        'parameters: {path.center_elevation: [0.05, 1.2]}\n')
    out = tiny / 'errors'
    assert cp.main(['campaign', str(tiny / 'errors.yaml'), '--out', str(out), '--scheduler',
                    address, '--no-progress']) == 0
    rows = _rows(out)
    assert len(rows) == 8
    bad = [x for x in rows if x['status'] == 'error']
    good = [x for x in rows if x['status'] == 'ok']
    assert bad and good
    assert all('path leaves the kite domain' in x['error'] for x in bad)
    # the wall-clock mode says so in every row and in the report
    assert {x['mode'] for x in rows} == {'wall_clock'}
    assert all(x['timing']['budget'] > 0.0 for x in good)
    assert 'budget mode wall_clock' in (out / 'report.md').read_text()
    assert 'path leaves the kite domain' in (out / 'report.md').read_text()


def test_the_domain_of_attraction_grid_runs_per_case_and_is_mapped(tiny, cluster):
    # 3 x 2 starts (d = -120, 0, 120 m; eta = 0, 180 deg): K_GL captures from all (the
    # paper's global domain), fixed L1 = L0 = 20 m from none of the starts flying away
    # (eta = 180 deg: wings level, as it has no reference point, never turns back)
    address, _ = cluster
    (tiny / 'doa.yaml').write_text(
        'scenarios: [gc_offset]\ncontrollers: [guidance, fixed_l1]\nduration: 2.0\n'
        'doa: {size: [3, 2], duration: 30.0}\n'
        'set: {envelope.enabled: false}\n')   # the laws' own domains, not the escape's
    out = tiny / 'doa'
    assert cp.main(['campaign', str(tiny / 'doa.yaml'), '--out', str(out), '--scheduler',
                    address, '--no-progress']) == 0
    rows = [r for r in _rows(out) if r['phase'] == 'doa']
    assert len(rows) == 2 * 6 and len({r['key'] for r in rows}) == 12
    captured = {(r['controller'], tuple(r['cell'])): r['metrics']['captured'] for r in rows}
    assert all(captured[('guidance', (i, j))] for i in range(2) for j in range(3))
    assert not any(captured[('fixed_l1', (1, j))] for j in range(3))
    text = (out / 'report.md').read_text()
    assert '## Domain of attraction' in text
    assert (out / 'doa_case0.png').is_file()


def test_without_a_deadline_the_solver_alone_decides():
    from kite_mpc.evaluation import controllers as ctl
    from kite_mpc.evaluation import scenarios as sc
    setup = sc.load_setup()
    scenario = sc.scenarios_by_name(['eight_paper'], duration=1.0)[0]

    def fly(mode, budget):
        c = ctl.make_controller('mpc_strict', setup.kite, setup.lookahead, setup.sample_period,
                                ctl.tick_budget(mode, budget), setup.mpc)
        try:
            return sc.simulate(setup, scenario, c, 1)
        finally:
            c.close()
    starved = fly('wall_clock', 1e-6)          # a deadline no solve can meet: all late
    assert set(starved.reason) == {'late'}
    a, b = fly('deterministic', 1e-6), fly('deterministic', 0.03)
    assert 'late' not in set(a.reason) and list(a.law).count('mpc') > 0
    assert a.roll_cmd.tobytes() == b.roll_cmd.tobytes()     # the budget plays no part
    # nor how the step waits (the shipped polling and wake-ahead under a deadline that a
    # solve never misses, against blocking without one): the same commands bit for bit
    roomy = fly('wall_clock', 10.0)
    assert 'late' not in set(roomy.reason)
    assert roomy.roll_cmd.tobytes() == a.roll_cmd.tobytes()


@pytest.mark.parametrize('change, named', [
    ('scenarios: [eight_nowhere]', 'eight_nowhere'),
    ('controllers: [guidance, mpc_turbo]', 'mpc_turbo'),
    ('parameters: {kite.mass: [50.0, 5.0]}', 'kite.mass'),
    ('parameters: {kite.masss: [5.0, 50.0]}', 'kite.masss'),
    ('parameters: {kite.mass: [0.1, 50.0]}', 'kite.mass'),      # outside the parameter's range
])
def test_bad_input_exits_2_naming_it_and_writes_nothing(tmp_path, capsys, change, named):
    doc = TINY.replace('scenarios: [eight_paper]\n', '').replace(
        'controllers: [guidance, mpc_strict]\n', '').replace(
        'parameters:\n  kite.mass: [15.0, 30.0]\n', '')
    keys = change.split(':')[0]
    base = {'scenarios': 'scenarios: [eight_paper]', 'controllers':
            'controllers: [guidance, mpc_strict]', 'parameters':
            'parameters: {kite.mass: [15.0, 30.0]}'}
    base[keys] = change
    (tmp_path / 'bad.yaml').write_text(doc + '\n'.join(base.values()) + '\n')
    out = tmp_path / 'out'
    assert cp.main(['campaign', str(tmp_path / 'bad.yaml'), '--out', str(out)]) == 2
    err = capsys.readouterr().err
    assert named in err
    assert not out.exists()


def test_an_unreachable_scheduler_exits_2_naming_it_and_writes_nothing(tmp_path, tiny, capsys):
    address = f'tcp://127.0.0.1:{free_port()}'       # nobody listens there
    out = tmp_path / 'out'
    assert cp.main(['campaign', str(tiny / 'tiny.yaml'), '--out', str(out), '--scheduler',
                    address, '--connect-timeout', '1']) == 2
    assert f'cannot reach the Dask scheduler {address}' in capsys.readouterr().err
    assert not out.exists()


def test_another_campaign_in_the_same_folder_is_refused(tiny, reference, capsys):
    out, _ = reference
    (tiny / 'other.yaml').write_text(TINY.replace('seeds: [1]', 'seeds: [1, 2]'))
    before = (out / 'runs.jsonl').read_bytes()
    assert cp.main(['campaign', str(tiny / 'other.yaml'), '--out', str(out)]) == 2
    assert 'differs in: seeds' in capsys.readouterr().err
    assert (out / 'runs.jsonl').read_bytes() == before


def test_cases_are_reproducible_and_do_not_depend_on_their_number():
    camp = cp.make_campaign(dict(scenarios=['eight_paper'], cases=50, seed=9, parameters={
        'kite.mass': [5.0, 50.0], 'kite.wing_area': {'min': 5.0, 'max': 40.0,
                                                     'scale': 'log'},
        'plant.wind_speed': [6.0, 16.0]}))
    cases = cp.sample_cases(camp)
    more = cp.sample_cases(cp.make_campaign(dict(scenarios=['eight_paper'], cases=80, seed=9,
                                                 parameters={
        'kite.mass': [5.0, 50.0], 'kite.wing_area': [5.0, 40.0, 'log'],
        'plant.wind_speed': [6.0, 16.0]})))
    assert more[:50] == cases
    mass = [ov['kite.mass'] for _, ov in cases]
    area = [ov['kite.wing_area'] for _, ov in cases]
    assert 5.0 <= min(mass) and max(mass) <= 50.0 and max(mass) - min(mass) > 30.0
    assert 5.0 <= min(area) and max(area) <= 40.0
    # log-uniform: about as many cases below the geometric mean sqrt(5 * 40) as above
    assert 15 <= sum(a < (5.0 * 40.0) ** 0.5 for a in area) <= 35
    other = cp.sample_cases(cp.make_campaign(dict(scenarios=['eight_paper'], cases=50, seed=10,
                                                  parameters={'kite.mass': [5.0, 50.0]})))
    assert [ov['kite.mass'] for _, ov in other] != mass


def test_the_key_is_a_function_of_the_run_not_of_the_order():
    from kite_mpc.evaluation import scenarios as sc
    s = sc.scenarios_by_name(['eight_paper'])[0]
    a = {'kite.mass': 20.0, 'guidance.lookahead': 6.0}
    b = {'guidance.lookahead': 6.0, 'kite.mass': 20.0}
    assert cp.run_key(a, s, 'guidance', 1, 'deterministic', 5.0) == \
        cp.run_key(b, s, 'guidance', 1, 'deterministic', 5.0)
    assert cp.run_key(a, s, 'guidance', 2, 'deterministic', 5.0) != \
        cp.run_key(a, s, 'guidance', 1, 'deterministic', 5.0)
    assert cp.run_key(dict(a, **{'kite.mass': 20.000001}), s, 'guidance', 1, 'deterministic',
                      5.0) != cp.run_key(a, s, 'guidance', 1, 'deterministic', 5.0)


def test_the_robustness_campaign_is_installed_and_valid():
    path = Path(get_package_share_directory('kite_mpc')) / 'config' / 'campaigns' / \
        'robustness.yaml'
    plan = cp.Plan.make(cp.load_campaign(path))
    assert len(plan.cases) >= 50 and plan.tuned
    names = {r.name for r in plan.campaign.parameters}
    assert {'kite.mass', 'kite.wing_area', 'plant.wind_speed', 'plant.roll_time_constant',
            'plant.position_noise', 'path.width', 'path.center_elevation'} <= names


def test_the_dynamic_robustness_campaign_is_valid_or_names_what_is_missing():
    # issue 23 item 4 on the dynamic plant (branch dynamic-plant): until that plant is in
    # the package, the campaign is refused naming exactly what this tree does not know
    path = Path(get_package_share_directory('kite_mpc')) / 'config' / 'campaigns' / \
        'robustness_dynamic.yaml'
    try:
        plan = cp.Plan.make(cp.load_campaign(path))
    except cp.CampaignError as err:
        assert 'eight_dynamic' in str(err) or 'plant.actuator_dead_time' in str(err), str(err)
    else:
        assert len(plan.cases) >= 50
        assert 'plant.actuator_dead_time' in {r.name for r in plan.campaign.parameters}


def test_a_torn_last_line_is_dropped_and_the_store_goes_on(tmp_path):
    store = Store(tmp_path)
    store.append({'key': 'a', 'metrics': {'x': 0.1 + 0.2, 'y': float('nan')}})
    store.close()
    with open(store.path, 'ab') as handle:
        handle.write(b'{"key": "b", "metr')       # a crash during the write
    rows = Store(tmp_path).load()
    assert list(rows) == ['a'] and rows['a']['metrics'] == {'x': 0.1 + 0.2, 'y': None}
    again = Store(tmp_path)
    again.append({'key': 'c'})
    again.close()
    assert list(Store(tmp_path).load()) == ['a', 'c']


def test_a_local_workers_heartbeat_failure_at_shutdown_is_not_logged_and_nothing_else_is(
        caplog):
    # Ctrl-C of a campaign closed the scheduler while a busy worker sent its heartbeat:
    # distributed's ERROR with a traceback reached the terminal (a CI run of the test above)
    import logging
    from kite_mpc.evaluation.campaign import task
    logger = logging.getLogger('distributed.worker')
    before = list(logger.filters)
    try:
        task.quiet_heartbeat()
        with caplog.at_level(logging.INFO, logger='distributed.worker'):
            try:
                raise OSError('Stream is closed')
            except OSError:
                logger.exception('Failed to communicate with scheduler during heartbeat.')
                logger.exception('Unexpected exception during heartbeat. Closing worker.')
            logger.error('some other error')
    finally:
        logger.filters[:] = before
    messages = [r.getMessage() for r in caplog.records if r.name == 'distributed.worker']
    assert messages == ['Unexpected exception during heartbeat. Closing worker.',
                        'some other error']
