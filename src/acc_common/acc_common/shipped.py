"""The stack's shipped parameter files (``acc-run --params NAME``, a sweep's ``stack: params``)
and the merge of parameter files per node, as ``--params`` gives them, later files winning."""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Iterable

from acc_common.config import ConfigError, read_yaml


def shipped_params(name_or_path: str) -> str:
    """A parameters file by path, or by the name of one shipped in acc_common/param_files
    (``--params supervised``, ``--params barrier``)."""
    if Path(name_or_path).is_file():
        return name_or_path
    shipped = resources.files('acc_common') / 'param_files' / f'{name_or_path}.yaml'
    if '/' not in name_or_path and shipped.is_file():
        return str(shipped)
    names = sorted(p.name[:-5] for p in (resources.files('acc_common') / 'param_files').iterdir()
                   if p.name.endswith('.yaml'))
    raise ConfigError(f'--params {name_or_path}: no such file, nor a shipped parameters file '
                      f'({names})')


def merged_parameters(files: Iterable[str], wiring: dict | None = None) -> dict[str, dict]:
    """Per node name, the ``ros__parameters`` of the YAML ``files`` (later wins), then
    ``wiring``; what decides a node's inputs and outputs (see ``CountedNode.io``)."""
    merged: dict[str, dict] = {}
    for path in files:
        data = read_yaml(path, 'parameters file') or {}
        if not isinstance(data, dict):
            raise ConfigError(f'parameters file {path}: expected a mapping of node names, got '
                              f'{type(data).__name__}')
        for name, section in data.items():
            params = section.get('ros__parameters', {}) if isinstance(section, dict) else None
            if not isinstance(params, dict):
                raise ConfigError(f'parameters file {path}: {name}: expected '
                                  '"ros__parameters:" with a mapping of parameters')
            merged.setdefault(str(name).lstrip('/'), {}).update(params)
    for name, params in (wiring or {}).items():
        merged.setdefault(name, {}).update(params)
    return merged
