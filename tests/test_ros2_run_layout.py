"""``ros2 run`` readiness: after ``colcon build`` every node resolves and runs the ROS way.

There is no ``ros2`` command on PyPI, so this test does what ``ros2 run PKG EXE`` does: find the
package prefix in the ament index (``AMENT_PREFIX_PATH`` from ``install/setup.bash``), take
``<prefix>/lib/<pkg>/<exe>``, and execute it.  The four executables started that way form the
graph and drive; the test listens to the estimates they publish.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from acc_bringup.graph import start_condition
from acc_common import topics
from acc_common.trust import new_key_file

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
EXECUTABLES = {'vehicle_sim': 'vehicle_sim', 'acc_outer': 'acc_outer',
               'adaptive_inner': 'adaptive_inner', 'rls_monitor': 'rls_monitor',
               'safety_supervisor': 'safety_supervisor', 'acc_bringup': 'acc-run'}
COLCON = shutil.which('colcon', path=str(Path(sys.executable).parent)) or shutil.which('colcon')

RESOLVE = r'''
import json, os, sys
from ament_index_python.packages import get_package_prefix, get_packages_with_prefixes
wanted = json.loads(sys.argv[1])
found = {pkg: os.path.join(get_package_prefix(pkg), 'lib', pkg, exe)
         for pkg, exe in wanted.items()}
print(json.dumps({'executables': found, 'packages': sorted(get_packages_with_prefixes())}))
'''


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    if COLCON is None:
        pytest.fail('colcon is not installed (it is pinned in requirements.lock)')
    base = tmp_path_factory.mktemp('ws')
    proc = subprocess.run([COLCON, '--log-base', str(base / 'log'), 'build', '--base-paths',
                           str(ROOT / 'ros2_ws' / 'src'), '--build-base', str(base / 'build'),
                           '--install-base', str(base / 'install')],
                          capture_output=True, text=True, timeout=600, cwd=base)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return base / 'install'


def sourced_env(install: Path) -> dict:
    """The environment after ``source install/setup.bash`` on top of the virtual env."""
    env = dict(os.environ, AMENT_PREFIX_PATH=sys.prefix)
    out = subprocess.run(['bash', '-c', f'source "{install}/setup.bash" && env -0'], env=env,
                         capture_output=True, check=True).stdout
    return dict(item.split('=', 1) for item in out.decode().split('\0') if '=' in item)


def resolve(env: dict) -> dict:
    import json
    proc = subprocess.run([sys.executable, '-c', RESOLVE, json.dumps(EXECUTABLES)], env=env,
                          capture_output=True, text=True, check=True)
    return json.loads(proc.stdout)


def run_graph(commands: dict[str, list[str]], env: dict, logs: Path,
              ended: list | None = None) -> tuple[dict, dict]:
    """Start each command (name: argv, in order; the simulator last) with its output in
    ``logs/<name>.log``, wait for the simulator to end the drive and up to 20 s for the others
    to end with it (``ended`` gets the names of those that did), stop the rest; returns the
    exit codes and the logs by name."""
    procs = {}
    try:
        for name, argv in commands.items():
            with open(logs / f'{name}.log', 'w') as log:
                procs[name] = subprocess.Popen(argv, env=env, stdout=log,
                                               stderr=subprocess.STDOUT)
        procs['vehicle_sim'].wait(timeout=120)
        deadline = time.monotonic() + 20.0
        while any(p.poll() is None for p in procs.values()) and time.monotonic() < deadline:
            time.sleep(0.1)
        if ended is not None:
            ended += [name for name, p in procs.items() if p.poll() is not None]
    finally:
        codes = stop_all(procs)
    return codes, {name: (logs / f'{name}.log').read_text() for name in procs}


def stop_all(procs: dict) -> dict:
    """SIGINT to every process still running, then their exit codes (one that does not stop
    within 20 s is killed: never leave a node behind)."""
    for proc in procs.values():
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    codes = {}
    for name, proc in procs.items():
        try:
            codes[name] = proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            codes[name] = proc.wait(timeout=20)
    return codes


def test_packages_are_in_the_ament_index_with_their_executables(workspace):
    env = sourced_env(workspace)
    index = resolve(env)
    for pkg in EXECUTABLES:
        assert pkg in index['packages']
        exe = Path(index['executables'][pkg])
        assert exe.is_file() and os.access(exe, os.X_OK), exe
        assert exe.parent == workspace / pkg / 'lib' / pkg
    # Interface packages of the wheels are visible too (what ros2 tools need).
    assert {'std_msgs', 'geometry_msgs', 'rosgraph_msgs'} <= set(index['packages'])
    assert (workspace / 'vehicle_sim' / 'share' / 'vehicle_sim' / 'scenarios' /
            'reference.yaml').is_file()


def test_executables_started_like_ros2_run_form_the_graph_and_drive(workspace, tmp_path):
    """The four executables found through the ament index connect and drive 3 s.

    No probe of the test's own: the simulator keeps /rls/estimate in step (sync_topics) and
    finishes only once the estimate of the last sample is out, and every node reports what it
    published (report_path), so the drive itself shows that each executable publishes.
    """
    env = sourced_env(workspace)
    executables = resolve(env)['executables']
    wiring = start_condition()
    # duration_s is the simulator's (a node refuses a parameter it does not have)
    sim_args = [arg for key, value in {**wiring, 'duration_s': 3.0}.items() if value
                for arg in ('-p', f'{key}:={value}')]
    pkgs = ('acc_outer', 'adaptive_inner', 'rls_monitor', 'vehicle_sim')
    key = new_key_file(tmp_path / 'graph.key')  # as docs/running.md has it
    ended: list = []
    codes, logs = run_graph({pkg: [executables[pkg], '--ros-args', '-p',
                                   f'report_path:={tmp_path / pkg}.json', '-p', f'key_file:={key}',
                                   *(sim_args if pkg == 'vehicle_sim' else
                                     ['-p', 'exit_with_drive:=true'])]
                             for pkg in pkgs}, env, tmp_path, ended)
    assert codes == dict.fromkeys(pkgs, 0), logs
    # asked to, each ended with the drive, on the simulator's last word (else: Ctrl-C)
    assert sorted(ended) == sorted(pkgs), logs
    for pkg in pkgs[:3]:
        assert "the simulator's drive has ended (complete): ending" in logs[pkg], logs[pkg]
    published = {pkg: json.loads((tmp_path / f'{pkg}.json').read_text())['published']
                 for pkg in pkgs}
    # 301 control samples and the final state, on every per-sample topic of every node.
    assert published['rls_monitor'][topics.RLS_ESTIMATE] == 302
    assert published['adaptive_inner'][topics.TORQUE_CMD] == 302
    assert published['acc_outer'][topics.OUTER_STATE] == 302
    assert published['vehicle_sim'][topics.VEHICLE_STATE] == 302
    sim_log = logs['vehicle_sim']
    assert "drive 'reference' complete: 302 samples" in sim_log
    # The code that ran is the colcon-installed copy (its scenario file), not the source tree.
    assert f"({workspace}/vehicle_sim/lib/python3.11/site-packages/vehicle_sim/scenarios/" \
        "reference.yaml)" in sim_log


def test_a_platoon_started_like_ros2_run_with_a_namespace_per_car(workspace, tmp_path):
    """``ros2 run vehicle_sim vehicle_sim`` with ``platoon_vehicles:=2``, and each follower's
    stack ``ros2 run <pkg> <exe> --ros-args -r __ns:=/car<i>`` (found through the ament index):
    both cars drive 2 s in lockstep, every node publishing in its car's namespace."""
    from acc_bringup.graph import platoon_node_params, platoon_start_condition
    env = sourced_env(workspace)
    executables = resolve(env)['executables']
    wiring = platoon_start_condition(2)
    sim_args = [arg for key, value in {**wiring, 'duration_s': 2.0}.items() if value
                for arg in ('-p', f'{key}:={value}')]
    car_params = platoon_node_params()
    key = new_key_file(tmp_path / 'graph.key')
    commands = {f'{car}.{pkg}': [executables[pkg], '--ros-args', '-r', f'__ns:=/{car}',
                                 '-p', f'report_path:={tmp_path / car}.{pkg}.json',
                                 '-p', f'key_file:={key}',
                                 '-p', f'trusted_writers:={car_params[pkg]["trusted_writers"]}']
                for car in ('car1', 'car2') for pkg in ('acc_outer', 'adaptive_inner',
                                                       'rls_monitor')}
    commands['vehicle_sim'] = [executables['vehicle_sim'], '--ros-args', '-p',
                               f'report_path:={tmp_path / "vehicle_sim"}.json',
                               '-p', f'key_file:={key}', *sim_args]
    codes, logs = run_graph(commands, env, tmp_path)
    assert codes == dict.fromkeys(commands, 0), logs
    assert "drive 'reference_platoon_2' complete: 202 samples" in logs['vehicle_sim'], logs
    for car in ('car1', 'car2'):  # 201 control samples and the final state, per car
        published = {pkg: json.loads((tmp_path / f'{car}.{pkg}.json').read_text())['published']
                     for pkg in ('acc_outer', 'adaptive_inner', 'rls_monitor')}
        assert published['acc_outer'][f'/{car}{topics.OUTER_STATE}'] == 202
        assert published['adaptive_inner'][f'/{car}{topics.TORQUE_CMD}'] == 202
        assert published['rls_monitor'][f'/{car}{topics.RLS_ESTIMATE}'] == 202
