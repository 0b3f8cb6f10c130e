"""The node graph: which nodes make a drive, and the wiring the simulator waits for."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Iterable, Sequence

from acc_common import topics
from acc_outer.node import AccOuterNode
from adaptive_inner.node import AdaptiveInnerNode
from rls_monitor.node import RlsMonitorNode
from vehicle_sim.node import VehicleSimNode


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph: its package, class, and the module ``python -m`` runs."""

    name: str
    package: str
    cls: type

    @property
    def module(self) -> str:
        return f'{self.package}.node'


NODES: tuple[NodeSpec, ...] = (
    NodeSpec('vehicle_sim', 'vehicle_sim', VehicleSimNode),
    NodeSpec('acc_outer', 'acc_outer', AccOuterNode),
    NodeSpec('adaptive_inner', 'adaptive_inner', AdaptiveInnerNode),
    NodeSpec('rls_monitor', 'rls_monitor', RlsMonitorNode),
)

#: Consumers outside the lockstep loop that the simulator keeps in step (nothing lost).
SYNC_TOPICS = (topics.RLS_ESTIMATE,)


def start_condition(extra_subscriptions: Iterable[str] = (),
                    nodes: Sequence[NodeSpec] = NODES) -> dict[str, str]:
    """Parameters that make the simulator wait until every edge of the graph exists.

    Every input of every node (and ``extra_subscriptions``, e.g. a monitor's or a recorder's)
    must be subscribed, and every output published, before ``t_0`` goes out.
    """
    subscribers: Counter = Counter()
    publishers: Counter = Counter()
    for spec in nodes:
        subscribers.update(spec.cls.INPUTS)
        publishers.update(t for t in spec.cls.OUTPUTS if t != topics.CLOCK)
    subscribers.update(extra_subscriptions)
    subscribers.update(SYNC_TOPICS)
    fmt = lambda c: ','.join(f'{t}={n}' for t, n in sorted(c.items()))  # noqa: E731
    return {'start_subscribers': fmt(subscribers), 'start_publishers': fmt(publishers),
            'sync_topics': ','.join(SYNC_TOPICS)}
