"""The node graph: which nodes make a drive, and the wiring the simulator waits for."""

from __future__ import annotations

import importlib
from collections import Counter
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

from acc_common import topics


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph: its name, the module ``python -m`` runs, and its class."""

    name: str
    module: str
    class_name: str

    @property
    def cls(self) -> Any:  # a node class: io(params), INPUTS, OUTPUTS
        return getattr(importlib.import_module(self.module), self.class_name)


NODES: tuple[NodeSpec, ...] = (
    NodeSpec('vehicle_sim', 'vehicle_sim.node', 'VehicleSimNode'),
    NodeSpec('acc_outer', 'acc_outer.node', 'AccOuterNode'),
    NodeSpec('adaptive_inner', 'adaptive_inner.node', 'AdaptiveInnerNode'),
    NodeSpec('rls_monitor', 'rls_monitor.node', 'RlsMonitorNode'),
)

#: The safety supervisor, on the command path with ``acc-run --supervisor``.
SUPERVISOR = NodeSpec('safety_supervisor', 'safety_supervisor.node', 'SafetySupervisorNode')

#: Parameters the supervised graph gives its nodes (the wiring, not tuning).
#: The consumers of /powertrain/torque_cmd then trust the supervisor's command, not the
#: inner loop's (acc_common.trust).
SUPERVISED_WIRING: dict[str, dict[str, Any]] = {
    'adaptive_inner': {'supervised': True, 'use_powertrain_status': True},
    'vehicle_sim': {'trusted_writers': f'{topics.TORQUE_CMD}=safety_supervisor'},
    'rls_monitor': {'trusted_writers': f'{topics.TORQUE_CMD}=safety_supervisor'},
    'recorder': {'trusted_writers': f'{topics.TORQUE_CMD}=safety_supervisor'},
}


def graph_nodes(supervised: bool = False) -> tuple[NodeSpec, ...]:
    """The nodes of a drive: the lesson's four, and the supervisor if ``supervised``."""
    return NODES + ((SUPERVISOR,) if supervised else ())


def check_parameter_names(node: str, names: Iterable[str], where: str = '') -> None:
    """Raise :class:`ConfigError` in one line when ``names`` holds a parameter the node
    ``node`` does not declare, naming the nearest declared one (rclpy ignores such an
    override: the drive would run on the default and say nothing).  Nodes this registry does
    not build alone (the recorder needs its output) are not checked here; they refuse at
    start-up."""
    from acc_common.params import refuse_undeclared
    spec = REGISTRY.get(node)
    if spec is None or spec is RECORDER:
        return
    refuse_undeclared(node, names, spec.cls.declared_parameters(node), where)


#: The recorder, started by acc-run unless --no-record.
RECORDER = NodeSpec('recorder', 'acc_bringup.recorder', 'RecorderNode')

#: Every node of the stack by name: the one registry acc-run, the recorder and acc-whatif use.
REGISTRY: dict[str, NodeSpec] = {spec.name: spec for spec in NODES + (SUPERVISOR, RECORDER)}
#: The controllers acc-whatif can drive open loop from a recording (their inputs recorded).
WHATIF_NODES = ('acc_outer', 'adaptive_inner', 'rls_monitor')

#: Consumers outside the lockstep loop that the simulator keeps in step (nothing lost).
SYNC_TOPICS = (topics.RLS_ESTIMATE,)


def start_condition(extra_subscriptions: Iterable[str] = (),
                    nodes: Sequence[NodeSpec] = NODES, record: bool = False,
                    params: dict[str, dict] | None = None) -> dict[str, str]:
    """Parameters that make the simulator wait until every edge of the graph exists.

    Every input of every node (and ``extra_subscriptions``, e.g. a monitor's) must be
    subscribed, and every output published, before ``t_0`` goes out, and every node's writers
    matched to as many readers on the writing side (``start_matched_nodes``); with ``record`` the
    recorder's subscriptions too, and the simulator keeps the recorder in step.  ``params``
    (per node name, see :func:`merged_parameters`) decide the topics of nodes whose wiring
    depends on them.
    """
    subscribers: Counter = Counter()
    publishers: Counter = Counter()
    for spec in nodes:
        inputs, outputs = spec.cls.io((params or {}).get(spec.name, {}))
        subscribers.update(inputs)
        publishers.update(t for t in outputs if t != topics.CLOCK)
    subscribers.update(extra_subscriptions)
    sync = list(SYNC_TOPICS)
    ready = []
    if record:
        recorder = RECORDER.cls
        subscribers.update(recorder.io((params or {}).get('recorder', {}))[0])
        sync.extend(recorder.OUTPUTS)
        ready.extend(recorder.OUTPUTS)
    subscribers.update(sync)
    matched = [spec.name for spec in nodes if spec.name != 'vehicle_sim']  # sees its own
    if record:
        matched.append(RECORDER.name)
    fmt = lambda c: ','.join(f'{t}={n}' for t, n in sorted(c.items()))  # noqa: E731
    return {'start_subscribers': fmt(subscribers), 'start_publishers': fmt(publishers),
            'sync_topics': ','.join(sync), 'start_ready_topics': ','.join(ready),
            'start_matched_nodes': ','.join(matched)}


def platoon_start_condition(n: int, extra_subscriptions: Iterable[str] = (),
                            nodes: Sequence[NodeSpec] = NODES, record: bool = False,
                            params: dict[str, dict] | None = None) -> dict[str, Any]:
    """:func:`start_condition` for a platoon of ``n`` followers: every vehicle topic of it for
    each car (``/car<i>/ego/pose``, ...), each car's nodes named ``car<i>/<node>`` in
    ``start_matched_nodes`` (they report in their car's namespace), and the simulator's
    ``platoon_vehicles``.  A car's stack is the graph's ``nodes`` under ``/car<i>``; with
    ``record``, one recorder in the simulator's namespace records every car
    (:func:`platoon_recorder_params`)."""
    one = start_condition(extra_subscriptions, nodes, record=record, params=params)
    cars = [f'/car{i}' for i in range(1, n + 1)]

    def each(items: str, sep: str = '=') -> str:
        out = []
        for item in filter(None, items.split(',')):
            name = item.split(sep)[0]
            out += ([item] if name in topics.SHARED or name not in topics.VEHICLE
                    else [car + item for car in cars])
        return ','.join(out)
    return {'start_subscribers': each(one['start_subscribers']),
            'start_publishers': each(one['start_publishers']),
            'sync_topics': each(one['sync_topics']),
            'start_ready_topics': each(one['start_ready_topics']),
            'start_matched_nodes': ','.join(
                [f'{car[1:]}/{name}' for car in cars
                 for name in filter(None, one['start_matched_nodes'].split(','))
                 if name != RECORDER.name] + ([RECORDER.name] if record else [])),
            'platoon_vehicles': n}


def platoon_trusted_writers(inputs: Iterable[str], simulator: str = '/vehicle_sim') -> str:
    """``trusted_writers`` for a car's node in a platoon: what the simulator publishes comes
    from ``simulator`` (outside the car's namespace); the car's own nodes keep the defaults."""
    from acc_common.trust import DEFAULT_WRITERS
    return ','.join(f'{t}={simulator}' for t in inputs
                    if DEFAULT_WRITERS.get(t) == ('vehicle_sim',))


def platoon_recorder_params(n: int, supervised: bool = False) -> dict[str, str]:
    """The recorder's parameters for a platoon of ``n``: every car's topics of the lesson's
    graph (``/car<i>/ego/pose``, ...; the supervisor's too when ``supervised``) besides
    ``/clock`` and ``/diagnostics``, its progress on every car's per-sample topics, and the
    writer it trusts on each: the simulator for what it publishes, the car's own node for the
    rest (the supervisor for the command when ``supervised``)."""
    from acc_common.graph_topics import DEFAULT_TOPICS, PER_SAMPLE, SUPERVISED_TOPICS
    from acc_common.trust import DEFAULT_WRITERS
    recorded, followed, trusted = [], [], []
    writers = dict(DEFAULT_WRITERS)
    if supervised:
        writers[topics.TORQUE_CMD] = (SUPERVISOR.name,)
    for topic in DEFAULT_TOPICS + (SUPERVISED_TOPICS if supervised else ()):
        if topic not in topics.VEHICLE:
            recorded.append(topic)
            followed += [topic] if topic in PER_SAMPLE else []
            continue
        for i in range(1, n + 1):
            name = f'/car{i}{topic}'
            recorded.append(name)
            followed += [name] if topic in PER_SAMPLE else []
            trusted.append(f'{name}=' + '|'.join(
                '/vehicle_sim' if w == 'vehicle_sim' else f'/car{i}/{w}'
                for w in writers.get(topic, ())))
    # every node's parameters, as each announces them (the simulator's, each car's stack's)
    nodes = [NODES[0].name] + [f'car{i}/{spec.name}' for i in range(1, n + 1)
                               for spec in platoon_stack(supervised)]
    return {'topics': ','.join(recorded), 'progress_topics': ','.join(followed),
            'trusted_writers': ','.join(t for t in trusted if not t.endswith('=')),
            'parameter_nodes': ','.join(nodes)}


def platoon_stack(supervised: bool = False) -> tuple[NodeSpec, ...]:
    """The nodes of each car of a platoon: the graph's but the simulator (and the supervisor,
    on the car's command path, when ``supervised``)."""
    return graph_nodes(supervised)[1:]


def platoon_node_params(supervised: bool = False,
                        base: dict[str, dict] | None = None) -> dict[str, dict]:
    """Per node name, the parameters every car's copy of it gets: ``base`` (e.g. the shipped
    ``supervised`` file's, by node name), the supervised wiring, and the writers it trusts --
    the simulator outside the car's namespace for what it publishes, the car's own nodes for
    the rest (the supervisor on the command path when ``supervised``)."""
    base = base or {}
    out: dict[str, dict] = {}
    for spec in platoon_stack(supervised):
        own = dict(base.get(spec.name, {}))
        wiring = dict(SUPERVISED_WIRING.get(spec.name, {})) if supervised else {}
        supervisor_trust = wiring.pop('trusted_writers', '')  # the command from the supervisor
        own.update(wiring)
        inputs = spec.cls.io(own)[0]
        own['trusted_writers'] = ','.join(filter(None, [platoon_trusted_writers(inputs),
                                                        supervisor_trust]))
        if spec.name == SUPERVISOR.name:  # lockstep: the simulator waits, so may it
            own.setdefault('request_wait_s', 2.0)
        out[spec.name] = own
    return out


def platoon_sim_params(supervised: bool = False,
                       base: dict[str, dict] | None = None) -> dict[str, Any]:
    """The platoon simulator's parameters beyond its wiring: ``base``'s for ``vehicle_sim``,
    and with ``supervised`` each car's command from that car's supervisor."""
    return {**(base or {}).get('vehicle_sim', {}),
            **(SUPERVISED_WIRING['vehicle_sim'] if supervised else {})}
