"""acc-sweep: a sweep of a scenario family through the whole supervised stack, its table,
report and failure files; resumable; the same table on local processes and on Dask; the
falsification; and one-line errors for bad specs."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from acc_studies.batch import FIGURES
from acc_studies.sweep import Sweep, falsify, load_spec, main

SPEC = {
    'name': 'small', 'family': 'lead_braking', 'base': 'truck_brake_laden_flat',
    'duration_s': 12.0, 'stack': {'params': ['supervised'], 'supervisor': True},
    'parameters': {'speed_mps': {'range': [10.0, 30.0]}, 'headway_s': {'range': [0.4, 2.0]},
                   'decel_mps2': {'range': [3.0, 9.0]},
                   'sensors.lead_position.noise_std': {'values': [0.0, 0.2]}},
    'fixed': {'brake_at_s': 2.0}, 'sampling': {'method': 'lhs', 'drives': 24, 'seed': 5},
    'chunk': 8,
    # a margin the stack does not keep everywhere: failures to write and replay
    'pass': {'min_gap_m': 10.0},
}


def write_spec(folder, **changes):
    spec = {**SPEC, **changes}
    path = folder / f'{spec["name"]}.yaml'
    path.write_text(yaml.safe_dump(spec), encoding='utf-8')
    return path


def table_of(out):
    return pq.read_table(out / 'results.parquet').to_pydict()


def same_table(a, b) -> bool:
    """Column for column equal, NaN equal to NaN (no collision is NaN)."""
    if set(a) != set(b):
        return False
    for name in a:
        x, y = np.asarray(a[name]), np.asarray(b[name])
        same = np.array_equal(x, y, equal_nan=True) if x.dtype.kind == 'f' else np.array_equal(
            x, y)
        if not same:
            return False
    return True


@pytest.fixture(scope='module')
def swept(tmp_path_factory):
    folder = tmp_path_factory.mktemp('sweep')
    spec = write_spec(folder)
    out = folder / 'out'
    code = main([str(spec), '--out', str(out), '--no-progress'])
    return spec, out, code


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_a_sweep_writes_a_row_per_drive_a_report_and_a_scenario_per_failure(swept):
    spec, out, code = swept
    table = table_of(out)
    assert sorted(table['drive']) == list(range(24)), 'every drive once'
    assert set(FIGURES) | {'drive', 'seed', 'verdict', 'speed_mps'} <= set(table)
    verdict = np.array(table['verdict'])
    fails = np.count_nonzero(verdict == 'fail')
    assert 0 < fails < 24 and code == 1, 'failures are found and fail the command'
    assert len(list((out / 'failures').glob('drive-*.yaml'))) == fails
    report = (out / 'report.md').read_text()
    assert 'collisions among the preventable' in report and 'drive-' in report
    for png in ('pass_fail.png', 'histograms.png', 'worst.png'):
        assert (out / png).stat().st_size > 10_000
    # the sampled values are the spec's
    assert min(table['speed_mps']) >= 10.0 and max(table['speed_mps']) <= 30.0
    assert set(table['sensors.lead_position.noise_std']) == {0.0, 0.2}


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_a_failure_replays_through_the_graph_recorded(swept, tmp_path):
    """acc-run of a failure's scenario file drives the graph (a process per node, recorded)
    to the same smallest gap as the sweep's batch."""
    spec, out, _ = swept
    table = table_of(out)
    worst = int(np.argmin(np.where(np.array(table['verdict']) == 'fail', table['min_gap_m'],
                                   np.inf)))
    drive = table['drive'][worst]
    scenario = out / 'failures' / f'drive-{drive}.yaml'
    run = tmp_path / 'replay'
    proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--scenario', str(scenario),
                           '--params', 'supervised', '--supervisor', '--out', str(run)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr  # no collision: the graph is ok
    metrics = json.loads((run / 'metrics.json').read_text())
    assert metrics['safety']['min_true_gap_m'] == pytest.approx(table['min_gap_m'][worst],
                                                                abs=1e-9)
    assert metrics['preventable'] and metrics['recording'] and list(run.glob('*.mcap'))


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_a_killed_sweep_resumes_without_running_a_drive_twice(tmp_path, swept):
    _, reference_out, _ = swept
    spec = write_spec(tmp_path)
    out = tmp_path / 'out'
    proc = subprocess.Popen([sys.executable, '-m', 'acc_studies.sweep', str(spec), '--out',
                             str(out), '--no-progress', '--no-plots'],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not list((out / 'chunks').glob('chunk-*.parquet')):
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    done_before = {p.name: p.stat().st_mtime_ns for p in (out / 'chunks').glob('*.parquet')}
    assert 1 <= len(done_before) < 3
    sweep = Sweep(str(spec), out)
    counts = sweep.run(progress=False)
    assert counts['resumed'] == 8 * len(done_before) and counts['run'] == 24 - counts['resumed']
    for name, stamp in done_before.items():  # the chunks done were not run again
        assert (out / 'chunks' / name).stat().st_mtime_ns == stamp
    sweep.merge()
    assert same_table(table_of(out), table_of(reference_out)), 'as without the kill'
    with pytest.raises(Exception, match='another sweep'):
        Sweep(str(write_spec(tmp_path, sampling={'method': 'lhs', 'drives': 24, 'seed': 6})),
              out).run(progress=False)


def _running(pid: int) -> bool:
    try:
        return open(f'/proc/{pid}/stat').read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_a_killed_sweep_leaves_no_worker_behind(tmp_path):
    spec = write_spec(tmp_path, sampling={'method': 'lhs', 'drives': 64, 'seed': 9})
    out = tmp_path / 'out'
    proc = subprocess.Popen([sys.executable, '-m', 'acc_studies.sweep', str(spec), '--out',
                             str(out), '--no-progress', '--no-plots', '--workers', '2'],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def children():
        kids = []
        for pid in filter(str.isdigit, os.listdir('/proc')):
            try:
                stat = open(f'/proc/{pid}/stat').read().rsplit(')', 1)[1].split()
                worker = b'spawn_main' in open(f'/proc/{pid}/cmdline', 'rb').read()
            except OSError:  # gone meanwhile
                continue
            if int(stat[1]) == proc.pid and stat[0] != 'Z' and worker:  # a pool worker
                kids.append(int(pid))
        return kids
    try:
        deadline = time.monotonic() + 120
        while len(children()) < 2:  # the pool's workers are up
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.05)
        workers = children()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    deadline = time.monotonic() + 20
    alive = workers
    while alive and time.monotonic() < deadline:
        alive = [pid for pid in workers if _running(pid)]
        time.sleep(0.1)
    assert not alive, f'workers {alive} outlived their sweep'


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_local_processes_and_dask_give_the_same_table(tmp_path, swept):
    from distributed import Client, LocalCluster
    _, reference_out, _ = swept
    spec = write_spec(tmp_path)
    local = Sweep(str(spec), tmp_path / 'processes')
    local.run(workers=2, progress=False)
    local.merge()
    assert same_table(table_of(tmp_path / 'processes'), table_of(reference_out))
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host='127.0.0.1',
                      dashboard_address=None) as cluster, Client(cluster):
        dask = Sweep(str(spec), tmp_path / 'dask')
        dask.run(scheduler=cluster.scheduler_address, progress=False)
    dask.merge()
    assert same_table(table_of(tmp_path / 'dask'), table_of(reference_out))


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_falsification_reports_the_worst_case_it_found(tmp_path):
    spec = load_spec(str(write_spec(tmp_path)))
    result = falsify(spec, budget=32, population=16, progress=False)
    history, worst = result['history'], result['worst']
    assert result['drives'] == 32 == len(history['robustness'])
    assert worst['robustness'] == min(history['robustness'])
    assert 1 <= worst['found_after_drives'] <= 32
    k = history['drive'].index(worst['drive'])
    assert history['min_gap_m'][k] == worst['min_gap_m']


@pytest.mark.parametrize('change, message', [
    ({'family': 'nope'}, "family 'nope' is not one of"),
    ({'parameters': {'speed_mps': {'range': [30.0, 10.0]}}}, 'is empty'),
    ({'parameters': {'speed': {'range': [1.0, 2.0]}}}, 'unknown parameter'),
    ({'parameters': {'decel_mps2': {'range': [3.0, 20.0]}}}, 'outside'),
    ({'sampling': {'method': 'magic', 'drives': 3}}, "method 'magic'"),
    ({'colour': 'red'}, 'unknown keys'),
    ({'parameters': {'speed_mps': [1, 2]}}, 'expected one of'),
    ({'horizon_max_s': 5.0}, 'is below the duration'),
])
def test_bad_specs_are_refused_in_one_line(tmp_path, capsys, change, message):
    spec = write_spec(tmp_path, **change)
    assert main([str(spec), '--out', str(tmp_path / 'o'), '--no-progress']) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and 'Traceback' not in err


def test_a_resume_after_the_stacks_parameters_changed_is_refused(tmp_path):
    """The table must be one stack's: chunks of the old parameters are not resumed under new
    ones (measured before: a sweep resumed all its chunks after supervised.yaml changed)."""
    from importlib import resources
    params = tmp_path / 'stack.yaml'
    params.write_text((resources.files('acc_common') / 'param_files' / 'supervised.yaml')
                      .read_text(encoding='utf-8'), encoding='utf-8')
    spec = write_spec(tmp_path, duration_s=1.0, stack={'params': [str(params)],
                                                       'supervisor': True},
                      sampling={'method': 'lhs', 'drives': 8, 'seed': 5})
    out = tmp_path / 'out'
    Sweep(str(spec), out).run(progress=False)
    assert Sweep(str(spec), out).run(progress=False)['resumed'] == 8  # unchanged: resumed
    params.write_text(params.read_text(encoding='utf-8').replace(
        'stop_decel_mps2: 1.0', 'stop_decel_mps2: 1.5'), encoding='utf-8')
    with pytest.raises(Exception, match='another sweep'):
        Sweep(str(spec), out).run(progress=False)


def test_the_replay_hint_names_the_worst_failure_and_the_stack_it_ran():
    """The falsifier once named a 1 m/s touch (drive 6, smallest gap 0) before a 10 m/s crash
    (drive 102, also 0) and left out --params supervised."""
    from importlib import resources

    from acc_studies.sweep import replay_command, severity
    spec = load_spec(str(resources.files('acc_studies') / 'sweeps' / 'lead_braking_truck.yaml'))
    table = {'drive': [6, 102, 7, 8], 'collision': [True, True, False, False],
             'collision_speed_mps': [1.0, 10.0, float('nan'), float('nan')],
             'min_gap_m': [0.0, 0.0, 1.2, 0.4]}
    order = sorted(range(4), key=lambda i: severity(table, i))
    assert [table['drive'][i] for i in order] == [102, 6, 8, 7]
    line = replay_command(spec, 'failures/drive-102.yaml')
    assert line == 'acc-run --scenario failures/drive-102.yaml --params supervised --supervisor'


def test_a_drive_still_mid_approach_at_the_longest_horizon_is_undecided_never_a_pass():
    from acc_studies.sweep import verdicts
    figures = {'preventable': np.array([1.0, 1.0, 0.0]), 'collision': np.array([False] * 3),
               'min_gap_m': np.array([10.0, 10.0, 10.0]), 'stuck': np.array([False] * 3),
               'approaching_at_end': np.array([False, True, True])}
    assert list(verdicts(figures, 2.0)) == ['pass', 'undecided', 'undecided']
    figures['min_gap_m'][1] = 1.0  # below the margin already: a failure whatever comes
    assert list(verdicts(figures, 2.0))[1] == 'fail'


def test_the_bar_moves_per_drive_within_a_chunk():
    """With --workers the bar once moved only when a whole chunk (512 drives) was done."""
    from importlib import resources

    from acc_studies.sweep import _drive_ticks
    spec = load_spec(str(resources.files('acc_studies') / 'sweeps' / 'lead_braking_truck.yaml'))
    said = []
    progress = _drive_ticks(spec, 512, 3, lambda k, now: said.append((k, now)))
    for _ in range(2501 // 200 + 1):
        progress(200)
    assert len(said) > 10 and all(k == 3 for k, _ in said)
    counts = [now for _, now in said]
    assert counts == sorted(set(counts)) and counts[-1] == 511  # the chunk's end says the last


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_an_unreachable_dask_scheduler_is_one_line_and_no_bar(tmp_path, capsys):
    spec = write_spec(tmp_path)
    code = main([str(spec), '--out', str(tmp_path / 'o'), '--scheduler', 'tcp://127.0.0.1:9'])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith('acc-sweep: could not reach the Dask scheduler at '
                                        'tcp://127.0.0.1:9'), err
    assert len(err.splitlines()) == 1 and 'drives' not in err
