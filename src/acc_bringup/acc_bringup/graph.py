"""The node graph: which nodes make a drive, and the wiring the simulator waits for."""

from __future__ import annotations

import importlib
from collections import Counter
from dataclasses import dataclass
from typing import Iterable, Sequence

from acc_common import topics


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph: its name, the module ``python -m`` runs, and its class."""

    name: str
    module: str
    class_name: str

    @property
    def cls(self) -> type:
        return getattr(importlib.import_module(self.module), self.class_name)


NODES: tuple[NodeSpec, ...] = (
    NodeSpec('vehicle_sim', 'vehicle_sim.node', 'VehicleSimNode'),
    NodeSpec('acc_outer', 'acc_outer.node', 'AccOuterNode'),
    NodeSpec('adaptive_inner', 'adaptive_inner.node', 'AdaptiveInnerNode'),
    NodeSpec('rls_monitor', 'rls_monitor.node', 'RlsMonitorNode'),
)

#: The recorder, started by acc-run unless --no-record.
RECORDER = NodeSpec('recorder', 'acc_bringup.recorder', 'RecorderNode')

#: Consumers outside the lockstep loop that the simulator keeps in step (nothing lost).
SYNC_TOPICS = (topics.RLS_ESTIMATE,)


def start_condition(extra_subscriptions: Iterable[str] = (),
                    nodes: Sequence[NodeSpec] = NODES, record: bool = False) -> dict[str, str]:
    """Parameters that make the simulator wait until every edge of the graph exists.

    Every input of every node (and ``extra_subscriptions``, e.g. a monitor's) must be
    subscribed, and every output published, before ``t_0`` goes out; with ``record`` the
    recorder's subscriptions too, and the simulator keeps the recorder in step.
    """
    subscribers: Counter = Counter()
    publishers: Counter = Counter()
    for spec in nodes:
        subscribers.update(spec.cls.INPUTS)
        publishers.update(t for t in spec.cls.OUTPUTS if t != topics.CLOCK)
    subscribers.update(extra_subscriptions)
    sync = list(SYNC_TOPICS)
    ready = []
    if record:
        recorder = RECORDER.cls
        subscribers.update(recorder.INPUTS)
        sync.extend(recorder.OUTPUTS)
        ready.extend(recorder.OUTPUTS)
    subscribers.update(sync)
    fmt = lambda c: ','.join(f'{t}={n}' for t, n in sorted(c.items()))  # noqa: E731
    return {'start_subscribers': fmt(subscribers), 'start_publishers': fmt(publishers),
            'sync_topics': ','.join(sync), 'start_ready_topics': ','.join(ready)}
