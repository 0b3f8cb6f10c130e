"""The graph's topics as the recordings know them (no ROS node here): every topic of the ACC
graph with its message type, what the recorder records by default and per sample, which
topics are rebuilt from others, and the message class of a type name.  The recorder, the graph
wiring, replay and what-if share these tables (they were the recorder's, and graph.py's wiring
reached back into the recorder for them)."""

from __future__ import annotations

import importlib
from typing import Any, Iterable

from acc_common import topics
from acc_common.derived import source_of

PARAMETER_EVENTS = '/parameter_events'

#: Topics of the graph and their types (recorded by default).
GRAPH_TOPICS: dict[str, str] = {
    topics.CLOCK: 'rosgraph_msgs/msg/Clock',
    topics.LEAD_POSE: 'geometry_msgs/msg/PoseStamped',
    topics.LEAD_TWIST: 'geometry_msgs/msg/TwistStamped',
    topics.EGO_POSE: 'geometry_msgs/msg/PoseStamped',
    topics.EGO_TWIST: 'geometry_msgs/msg/TwistStamped',
    topics.EGO_ACCEL: 'geometry_msgs/msg/AccelStamped',
    topics.TRUTH: 'std_msgs/msg/Float64MultiArray',
    topics.VEHICLE_STATE: 'std_msgs/msg/Float64MultiArray',
    topics.ACCEL_REF: 'geometry_msgs/msg/AccelStamped',
    topics.OUTER_STATE: 'std_msgs/msg/Float64MultiArray',
    topics.TORQUE_CMD: 'geometry_msgs/msg/WrenchStamped',
    topics.POWERTRAIN_STATUS: 'std_msgs/msg/Float64MultiArray',
    topics.TORQUE_REQUEST: 'geometry_msgs/msg/WrenchStamped',
    topics.SUPERVISOR_STATE: 'std_msgs/msg/Float64MultiArray',
    topics.INNER_STATE: 'std_msgs/msg/Float64MultiArray',
    topics.RLS_ESTIMATE: 'std_msgs/msg/Float64MultiArray',
    topics.DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
    # Every node announces its declared parameters here (and later changes): the recording
    # knows the parameters the drive ran with, which is what a what-if starts from.
    PARAMETER_EVENTS: 'rcl_interfaces/msg/ParameterEvent',
}
#: Topics the recorder reads but does not record, whose untrusted messages it keeps apart.
APART_TYPES: dict[str, str] = {topics.PARAMETERS: 'std_msgs/msg/String'}
#: Topics only the supervised graph (acc-run --supervisor) has.
SUPERVISED_TOPICS = (topics.TORQUE_REQUEST, topics.SUPERVISOR_STATE)
#: What the recorder records by default: the lesson's graph.
DEFAULT_TOPICS = tuple(t for t in GRAPH_TOPICS if t not in SUPERVISED_TOPICS)

#: Topics with one message per sample (progress is the slowest of these).
PER_SAMPLE = tuple(t for t in GRAPH_TOPICS if t not in (topics.DIAGNOSTICS, PARAMETER_EVENTS))


def graph_topic(name: str) -> str | None:
    """The graph topic ``name`` is: itself, or a vehicle topic under a namespace
    (``/car1/ego/pose`` -> ``/ego/pose``, a stack under ``__ns:=/car1`` or a platoon's car);
    None for a topic the graph does not have."""
    if name in GRAPH_TOPICS:
        return name
    parts = name.strip('/').split('/')
    for i in range(1, len(parts)):
        candidate = '/' + '/'.join(parts[i:])
        if candidate in GRAPH_TOPICS and candidate in topics.VEHICLE:
            return candidate
    return None


def derived_source(name: str) -> str | None:
    """The topic a derived standard topic is rebuilt from (``/car1/ego/pose`` ->
    ``/car1/vehicle_sim/state``, ``/acc/accel_ref`` -> ``/acc_outer/state``); None for any
    other topic."""
    graph = graph_topic(name)
    return source_of(name, graph) if graph in topics.DERIVED_FROM else None


def rebuilt_from(names: Iterable[str]) -> dict[str, list[tuple[str, str]]]:
    """Per source topic, the derived standard topics of ``names`` rebuilt from it, as
    ``(name, graph topic)``: what a recorder or a live view makes of each source message."""
    out: dict[str, list[tuple[str, str]]] = {}
    for name in names:
        graph = graph_topic(name)
        if graph in topics.DERIVED_FROM:
            out.setdefault(source_of(name, graph), []).append((name, graph))
    return out


def subscribed(names: Iterable[str]) -> list[str]:
    """What a recorder of ``names`` subscribes to: each of them but the derived standard topics,
    which it rebuilds from the topic they come from (subscribed in their place)."""
    out: list[str] = []
    for name in names:
        source = derived_source(name) or name
        if source not in out:
            out.append(source)
    return out


def message_class(type_name: str) -> Any:
    """``pkg/msg/Type`` -> the Python message class."""
    package, _, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.msg'), name)
