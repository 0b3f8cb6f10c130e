"""Every tool answers bad arguments and bad files with one line and exit 2, never a traceback;
acc-bag-recover keeps every intact chunk around a damaged one."""

import os
import struct
import subprocess
import sys

import pytest

MODULES = {'acc-run': 'acc_bringup.run', 'acc-analyze': 'acc_recordings.analyze',
           'acc-replay': 'acc_recordings.replay', 'acc-whatif': 'acc_bringup.whatif',
           'acc-bag-recover': 'acc_recordings.recover'}


def tool(name, *args, timeout=120):
    return subprocess.run([sys.executable, '-m', MODULES[name], *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


def assert_one_line(proc, *words):
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert 'Traceback' not in proc.stderr + proc.stdout
    lines = [line for line in proc.stderr.splitlines() if line.strip()
             and not line.startswith('usage:') and not line.startswith(' ')]
    assert len(lines) == 1, proc.stderr
    for word in words:
        assert word in lines[0], lines[0]


@pytest.fixture(scope='module')
def bad_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp('bad')
    files = {'random': os.urandom(5000), 'empty': b'', 'not_mcap': b'hello, world\n' * 100,
             'truncated': b'\x89MCAP0\r\n' + b'\x01' + struct.pack('<Q', 10**6) + b'x' * 100}
    paths = {}
    for name, data in files.items():
        paths[name] = folder / f'{name}.mcap'
        paths[name].write_bytes(data)
    empty_dir = folder / 'no_bag'
    empty_dir.mkdir()
    paths['empty_dir'] = empty_dir
    broken_meta = folder / 'broken_meta'
    broken_meta.mkdir()
    (broken_meta / 'metadata.yaml').write_text(': [ not yaml')
    paths['broken_meta'] = broken_meta
    return paths


@pytest.mark.parametrize('which', ['random', 'empty', 'not_mcap', 'truncated', 'empty_dir',
                                   'broken_meta'])
@pytest.mark.parametrize('name', ['acc-analyze', 'acc-replay', 'acc-whatif'])
def test_a_bad_recording_is_one_line(bad_files, name, which, tmp_path):
    extra = {'acc-whatif': ['--node', 'rls_monitor', '--out', tmp_path / 'w'],
             'acc-analyze': ['--out', tmp_path / 'a'], 'acc-replay': []}[name]
    assert_one_line(tool(name, bad_files[which], *extra), name)


@pytest.mark.parametrize('which', ['random', 'empty', 'not_mcap'])
def test_acc_bag_recover_refuses_what_is_not_mcap(bad_files, which, tmp_path):
    assert_one_line(tool('acc-bag-recover', bad_files[which], tmp_path / 'r'), 'not an MCAP')


@pytest.mark.parametrize('args, words', [
    (['--duration', 'inf'], ['--duration']),
    (['--duration', '-3'], ['--duration']),
    (['--command-timeout', 'nan'], ['--command-timeout']),
    (['--scenario', 'no_such_scenario'], ['unknown scenario']),
])
def test_acc_run_refuses_bad_arguments_in_one_line(args, words):
    assert_one_line(tool('acc-run', *args), *words)


def test_acc_run_refuses_bad_files_in_one_line(tmp_path):
    bad_yaml = tmp_path / 'bad.yaml'
    bad_yaml.write_text('acc_outer: [unclosed\n')
    assert_one_line(tool('acc-run', '--params', bad_yaml), 'not valid YAML')
    not_mapping = tmp_path / 'list.yaml'
    not_mapping.write_text('- 1\n- 2\n')
    assert_one_line(tool('acc-run', '--params', not_mapping), 'expected a mapping')
    typo_node = tmp_path / 'typo.yaml'
    typo_node.write_text('acc_outr:\n  ros__parameters:\n    time_headway_s: 2.0\n')
    assert_one_line(tool('acc-run', '--params', typo_node), "did you mean 'acc_outer'")
    huge = tmp_path / 'huge.yaml'
    huge.write_bytes(b'#' * 2_000_000)
    proc = tool('acc-run', '--scenario', huge, timeout=20)  # refused before parsing: fast
    assert_one_line(proc, 'refused before parsing')
    assert_one_line(tool('acc-run', '--params', huge, timeout=20), 'refused before parsing')
    binary = tmp_path / 'binary.yaml'
    binary.write_bytes(os.urandom(3000))
    assert_one_line(tool('acc-run', '--scenario', binary), 'scenario')
    assert_one_line(tool('acc-run', '--no-record', '--out', bad_yaml / 'out'), 'Not a directory')


@pytest.mark.ros
def test_acc_run_refuses_a_parameter_typo_with_the_nearest_name(tmp_path):
    """A bad file is exit 2 and one line, before anything starts (it once drove and failed
    with exit 1)."""
    typo = tmp_path / 'typo.yaml'
    typo.write_text('acc_outer:\n  ros__parameters:\n    time_headway: 2.0\n')
    proc = tool('acc-run', '--params', typo, '--in-process', '--no-record', '--out',
                tmp_path / 'run')
    assert_one_line(proc, "acc_outer: unknown parameter 'time_headway' (did you mean "
                    "'time_headway_s'?)", str(typo))
    assert not (tmp_path / 'run' / 'metrics.json').exists(), 'nothing driven'


@pytest.mark.ros
def test_acc_whatif_refuses_a_parameter_typo_with_the_nearest_name(tmp_path):
    """``-p forgetting:=0.99`` once ran 47 s on the default and said it used 0.99."""
    for extra in ([], ['--closed-loop']):
        proc = tool('acc-whatif', tmp_path / 'any.mcap', '--node', 'rls_monitor', '-p',
                    'forgetting:=0.99', '--out', tmp_path / 'out', *extra)
        assert_one_line(proc, "rls_monitor: unknown parameter 'forgetting' (did you mean "
                        "'forgetting_factor'?)")


def _chunks(data: bytes):
    pos, out = 8, []
    while pos + 9 <= len(data):
        opcode, (length,) = data[pos], struct.unpack_from('<Q', data, pos + 1)
        if opcode == 0x06:
            out.append((pos, length))
        if opcode == 0x0F:  # data end
            break
        pos += 9 + length
    return out


@pytest.mark.ros
@pytest.mark.slow
def test_acc_bag_recover_keeps_every_intact_chunk_around_a_damaged_one(reference_run, tmp_path):
    out, metrics = reference_run
    data = bytearray((out / f'{out.name}_0.mcap').read_bytes())
    chunks = _chunks(bytes(data))
    assert len(chunks) >= 5
    start, _ = chunks[2]  # damage the third chunk's compressed records, keep its framing
    data[start + 9 + 48:start + 9 + 248] = b'\x01' * 200
    damaged = tmp_path / 'damaged.mcap'
    damaged.write_bytes(bytes(data))
    proc = tool('acc-bag-recover', damaged, tmp_path / 'recovered')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert '1 damaged chunk skipped' in proc.stdout
    # every message of the file (the rebuilt standard topics too)
    total = sum(e['recorded'] for e in metrics['recording']['topics'].values())
    got = int(proc.stdout.split()[1])
    assert total * 0.8 < got < total, (got, total)
    analysis = tool('acc-analyze', tmp_path / 'recovered', '--no-plots')
    assert analysis.returncode == 0, analysis.stdout + analysis.stderr
    # the damaged original: acc-analyze skips the chunk, says so, and reads the rest
    direct = tool('acc-analyze', damaged, '--no-plots', '--out', tmp_path / 'direct')
    assert direct.returncode == 0 and 'WARNING' in direct.stderr and 'chunk' in direct.stderr


@pytest.mark.ros
def test_acc_run_quiet_prints_the_summary_only(tmp_path):
    """``--quiet`` once still printed the in-process nodes' and the recorder's INFO lines."""
    proc = tool('acc-run', '--in-process', '--duration', '1', '--out', tmp_path / 'q',
                '--quiet')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert '[INFO]' not in proc.stdout + proc.stderr
    assert proc.stdout.startswith('acc-run: scenario ')
    assert 'result                  ok' in proc.stdout
