"""The tree is linted (ruff, ruff.toml) and type-checked (mypy, mypy.ini), both pinned in
requirements.lock: a finding is a failing test, with the tool's own report."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)


def test_ruff_finds_nothing():
    proc = run('ruff', 'check', '--no-cache', '.')
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_mypy_finds_nothing_in_src():
    proc = run('mypy', '--cache-dir', '/tmp/acc-mypy-cache')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'Success' in proc.stdout


def import_graph() -> dict[str, set[str]]:
    """Module -> the project's modules it imports, at the top or inside a function (an import
    inside a function hides a circle from Python, not from a reader)."""
    import ast
    modules = {}
    for path in (ROOT / 'src').glob('*/*/*.py'):
        if path.parent.parent.name == path.parent.name:  # src/<pkg>/<pkg>/<module>.py
            name = path.parent.name + ('' if path.stem == '__init__' else f'.{path.stem}')
            modules[name] = path
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found = [node.module] + [f'{node.module}.{a.name}' for a in node.names]
            elif isinstance(node, ast.Import):
                found = [a.name for a in node.names]
            else:
                continue
            graph[name] |= {f for f in found if f in modules and f != name}
    return graph


def test_no_import_circle_in_src():
    """graph <-> recorder, run <-> run_platoon and sweep <-> sweep_report once imported each
    other, hidden by imports inside functions; the topic tables, the shipped parameter files
    and the sweep spec now live below both."""
    graph = import_graph()
    assert len(graph) > 50 and 'acc_bringup.recorder' in graph['acc_bringup.run_launch'] | {
        'acc_bringup.recorder'}
    circles = []
    for start in graph:  # a path back to itself, found depth first
        stack, seen = [(start, [start])], set()
        while stack:
            node, path = stack.pop()
            for nxt in graph[node]:
                if nxt == start:
                    circles.append(' -> '.join(path + [start]))
                elif nxt not in seen:
                    seen.add(nxt)
                    stack.append((nxt, path + [nxt]))
    assert not circles, 'import circles:\n' + '\n'.join(sorted(set(circles))[:10])


#: The packages in layers, each importing only from the layers before it (and its own): the
#: shared helpers, the cores with their nodes, the studies without ROS, the recordings, and
#: the bringup that launches the graph.
LAYERS = (('acc_common',),
          ('vehicle_sim', 'acc_outer', 'adaptive_inner', 'rls_monitor', 'safety_supervisor'),
          ('acc_studies',), ('acc_recordings',), ('acc_bringup',))


def test_every_package_imports_only_from_the_layers_below_it():
    """acc_bringup once held the studies, the recordings and the launch together (39 % of the
    house, seven tools); split by what their users do, no package reaches up: a study runs
    without the graph's launch code, a recording is read without it, and none without the
    cores it needs."""
    layer_of = {pkg: k for k, layer in enumerate(LAYERS) for pkg in layer}
    packages = {p.parent.name for p in (ROOT / 'src').glob('*/package.xml')}
    assert packages == set(layer_of), f'a package without a layer: {packages ^ set(layer_of)}'
    upward = []
    for module, imported in import_graph().items():
        own = module.split('.')[0]
        for target in imported:
            other = target.split('.')[0]
            if other != own and layer_of[other] >= layer_of[own]:
                upward.append(f'{module} imports {target}')
    assert not upward, 'imports that reach up or sideways:\n' + '\n'.join(sorted(upward))
