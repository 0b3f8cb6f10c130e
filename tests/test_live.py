"""The live view (acc-run --live, acc-live): a client speaking Foxglove's WebSocket protocol
subscribes to every channel while a drive runs and decodes every message with the class its
advertised ros2msg schema names; serving changes nothing of the drive."""

import json
import re
import runpy
import subprocess
import sys
from pathlib import Path

import pytest

from foxglove_client import FoxgloveClient, free_port

#: Per-sample topics the lesson's graph has (the supervised ones only with --supervisor).
PER_SAMPLE = ('/vehicle_sim/state', '/vehicle_sim/truth', '/acc_outer/state',
              '/adaptive_inner/state', '/rls/estimate', '/powertrain/torque_cmd',
              '/ego/pose', '/ego/twist', '/lead/pose', '/lead/twist', '/ego/accel',
              '/acc/accel_ref', '/powertrain/status')


def drive(tmp_path, name, *extra):
    out = tmp_path / name
    proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--duration', '20',
                           '--quiet', '--out', str(out), *extra],
                          capture_output=True, text=True, timeout=300)
    return proc, json.loads((out / 'metrics.json').read_text())


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('mode', [['--in-process'], []], ids=['one process', 'process per node'])
def test_a_foxglove_client_decodes_every_channel_and_the_drive_is_unchanged(tmp_path, mode):
    port = free_port()
    client = FoxgloveClient(port, run_s=240.0)
    client.start()
    proc, live = drive(tmp_path, 'live', '--live', str(port), *mode)
    client.join(30.0)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert client.subprotocol is not None and not client.errors, client.errors[:5]
    decoded = {t for t, n in client.decoded.items() if n > 0}
    assert len(decoded) >= 8, client.decoded
    samples = live['samples']
    for topic in PER_SAMPLE:  # every sample of the drive reached the client, decoded
        assert client.decoded[topic] == samples, (topic, client.decoded[topic], samples)
    state = client.last['/vehicle_sim/state']
    assert [d.label for d in state.layout.dim][:1] and len(state.data) > 5
    assert live['live']['served']['/vehicle_sim/state'] == samples
    assert 'live view' in proc.stdout
    # the same drive without the live view: the same figures, nothing lost either way
    _, plain = drive(tmp_path, 'plain', *mode)
    for key in ('min_gap_m', 'max_tracking_error_mps', 'final_b_hat'):
        assert live[key] == plain[key], key
    assert live['recording']['lost'] == 0 and plain['recording']['lost'] == 0
    assert live['ok'] and plain['ok']
    # the shipped layout's plots read fields the served messages have
    for topic, index in layout_paths():
        if topic in client.last:
            assert index < len(client.last[topic].data), (topic, index)


ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / 'docs' / 'foxglove' / 'acc_layout.json'


def layout_paths() -> list[tuple[str, int]]:
    config = json.loads(LAYOUT.read_text(encoding='utf-8'))['configById']
    return [(m.group(1), int(m.group(2))) for panel in config.values()
            for p in panel.get('paths', []) for m in [re.fullmatch(r'(/[\w/]+)\.data\[(\d+)\]',
                                                                   p['value'])]]


def test_the_shipped_foxglove_layout_is_generated_and_plots_served_fields():
    """docs/foxglove/acc_layout.json is scripts/foxglove_layout.py's output (so a field that
    moves in acc_common.fields moves in the layout), its plots cover what the docs promise,
    and every path is a served topic's field."""
    from acc_bringup.live import SERVED
    from acc_common.fields import LABELLED_FIELDS
    script = runpy.run_path(str(ROOT / 'scripts' / 'foxglove_layout.py'), run_name='layout')
    assert LAYOUT.read_text(encoding='utf-8') == json.dumps(script['layout'](), indent=2) + '\n'
    paths = layout_paths()
    assert len(paths) >= 15
    for topic, index in paths:
        assert topic in SERVED and 1 <= index <= len(LABELLED_FIELDS[topic]), (topic, index)
    served = {t for t, _ in paths}
    assert {'/acc_outer/state', '/vehicle_sim/state', '/rls/estimate', '/vehicle_sim/truth',
            '/safety_supervisor/state', '/adaptive_inner/state'} <= served


@pytest.mark.parametrize('args, says', [
    ([], 'give --key-file'), (['--unauthenticated', '--port', '0'], '--port must be'),
    (['--key-file', '/nonexistent/drive.key'], 'key file')])
def test_acc_live_refuses_what_it_cannot_serve_in_one_line(args, says):
    proc = subprocess.run([sys.executable, '-m', 'acc_bringup.live', *args],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and says in proc.stderr, proc.stderr
    assert 'Traceback' not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
