#!/usr/bin/env python3
"""Print the Markdown parameter tables of docs/parameters.md from the cores' config dataclasses.

The descriptions and ranges are the ones the nodes declare (acc_common.params), so the docs
cannot drift from the code: regenerate and paste after changing a config.
"""

from __future__ import annotations

from acc_common.config import field_specs
from acc_outer.policy import OuterConfig
from adaptive_inner.law import AdaptiveConfig
from rls_monitor.rls import RlsConfig
from safety_supervisor.supervisor import SupervisorConfig


def fmt(value) -> str:
    if isinstance(value, tuple):
        return '[' + ', '.join(f'{v:g}' for v in value) + ']'
    return f'{value:g}' if isinstance(value, float) else str(value)


def table(node: str, cls) -> str:
    rows = [f'**{node}**', '', '| parameter | default | range | description |',
            '|---|---|---|---|']
    for f in field_specs(cls):
        lo, hi = f.metadata['lo'], f.metadata['hi']
        rng = f'[{fmt(lo)}, {fmt(hi)}]' if lo is not None or hi is not None else ''
        rows.append(f'| `{f.name}` | {fmt(f.default)} | {rng} | {f.metadata["description"]} |')
    return '\n'.join(rows)


if __name__ == '__main__':
    print('\n\n'.join(table(n, c) for n, c in (('acc_outer', OuterConfig),
                                                ('adaptive_inner', AdaptiveConfig),
                                                ('rls_monitor', RlsConfig),
                                                ('safety_supervisor', SupervisorConfig))))
