"""Who may publish on the control path: each consumer accepts only the writers it expects.

DDS lets any participant on the domain write any topic.  Without a check, an outside process
that publishes ``/powertrain/torque_cmd`` drives the car, and one that publishes a sensor topic
a little faster than the simulator decides what the controllers see.  Each consumer therefore
checks the *writer* of every message it takes in: the endpoint GID that DDS delivers with the
message is looked up in the ROS graph (``get_publishers_info_by_topic``), and the writer's node
name must be one the graph's wiring expects for that topic (:data:`DEFAULT_WRITERS`, or the
node's ``trusted_writers`` parameter).  Anything else is dropped, counted and reported.

What this does not do: a node name is not a credential.  A process that names its node
``vehicle_sim`` passes the check (it then shows as a second writer of the same name, which the
consumers' conflict detection catches when its values differ).  Authentication needs DDS
Security (SROS2); see docs/threat_model.md for what the PyPI Fast DDS offers.

No ROS import here: the graph lookup is injected, so the check is testable without a graph.
"""

from __future__ import annotations

from collections import Counter
from typing import Callable, Collection, Iterable, Mapping

from acc_common import topics
from acc_common.topics import namespace_of

#: The node that publishes each graph topic in the lesson's graph (a supervised graph has the
#: supervisor write /powertrain/torque_cmd instead: acc-run says so in ``trusted_writers``).
DEFAULT_WRITERS: dict[str, tuple[str, ...]] = {
    **{t: ('vehicle_sim',) for t in (topics.CLOCK, topics.VEHICLE_STATE, topics.TRUTH,
                                      *topics.DERIVED)},
    topics.ACCEL_REF: ('acc_outer',),
    topics.OUTER_STATE: ('acc_outer',),
    topics.TORQUE_CMD: ('adaptive_inner',),
    topics.TORQUE_REQUEST: ('adaptive_inner',),
    topics.INNER_STATE: ('adaptive_inner',),
    topics.RLS_ESTIMATE: ('rls_monitor',),
    topics.SUPERVISOR_STATE: ('safety_supervisor',),
    topics.RECORDER_PROGRESS: ('recorder',),
    topics.MONITOR_PROGRESS: ('run_monitor',),
}

#: The node name the ROS graph gives a writer whose node it does not know yet.
UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'
#: How long a message of an unidentified writer is held for its node to become known [s].
IDENTIFY_TIMEOUT_S = 2.0
#: ``trusted_writers`` value that turns the check off; in a :class:`WriterCheck`'s allowed set,
#: every writer whose node the graph knows (a consumer that judges the writer by what it sends:
#: a node's report about itself, checked against the node that wrote it).
ANYONE = '*'
#: The recorder keeps what untrusted writers sent, apart: on this prefix + the topic.
UNTRUSTED_PREFIX = '/acc_graph/untrusted'


def is_own(writer: str, name: str, namespace: str = '/') -> bool:
    """A report or status named ``name`` (a node's name relative to ``namespace``:
    ``car1/acc_outer`` under ``/``) comes from that node itself: its writer ``writer`` (fully
    qualified, as :meth:`WriterCheck.verdict` names it) is that node."""
    return writer == f'{namespace.rstrip("/")}/{name}'


class WritersError(ValueError):
    """A ``trusted_writers`` value that does not parse."""


def parse_trusted(text: str) -> dict[str, tuple[str, ...]] | None:
    """``"/topic=node_a|node_b,/other=node_c"`` -> overrides of :data:`DEFAULT_WRITERS`
    (``""``: none; ``"*"``: None, every writer accepted)."""
    text = text.strip()
    if text == ANYONE:
        return None
    out: dict[str, tuple[str, ...]] = {}
    for item in filter(None, (part.strip() for part in text.split(','))):
        topic, sep, names = item.partition('=')
        nodes = tuple(n.strip() for n in names.split('|') if n.strip())
        if not sep or not topic.strip().startswith('/') or not nodes:
            raise WritersError(f'trusted_writers: expected "/topic=node[|node...]", got {item!r}')
        out[topic.strip()] = nodes
    return out


def trusted_writers(text: str, inputs: Iterable[str]) -> dict[str, frozenset[str]] | None:
    """The writers each of ``inputs`` accepts: the defaults, with the overrides of ``text``."""
    overrides = parse_trusted(text)
    if overrides is None:
        return None
    table = {**DEFAULT_WRITERS, **overrides}
    return {t: frozenset(table[t]) for t in inputs if t in table}


class WriterCheck:
    """Accept a message if its writer's node is expected on its topic.

    ``lookup(topic)`` gives ``(node_name, fully_qualified_name, gid_bytes)`` of every writer of
    the topic the graph knows now; it is asked again only for a GID not seen before.

    An allowed name without a slash (``vehicle_sim``) is a node of the checking node's own
    ``namespace`` (a vehicle's stack: ``/car1/acc_outer`` trusts ``/car1/vehicle_sim``, not
    ``/car2/vehicle_sim``); a fully qualified one (``/sim/vehicle_sim``) is that node anywhere.
    """

    def __init__(self, allowed: Mapping[str, Collection[str]] | None,
                 lookup: Callable[[str], Iterable[tuple[str, str, bytes]]],
                 namespace: str = '/') -> None:
        self.allowed = None if allowed is None else {t: frozenset(n) for t, n in
                                                     allowed.items()}
        self._lookup = lookup
        self.namespace = namespace
        self._names: dict[tuple[str, bytes], tuple[str, str]] = {}
        #: a writer once judged stays judged (its GID names one endpoint of one node)
        self._verdicts: dict[tuple[str, bytes], tuple[str, str]] = {}
        self.rejected: Counter = Counter()  # (topic, writer) -> messages dropped

    def writer(self, topic: str, gid: bytes) -> tuple[str, str] | None:
        """``(node_name, fully_qualified_name)`` of the writer with ``gid``, if the graph knows
        its node yet (DDS may announce a writer before the node that made it: such an entry is
        asked again next time, never kept)."""
        key = (topic, gid)
        if key not in self._names:
            for name, fqn, endpoint in self._lookup(topic):
                if name and name != UNKNOWN_NODE:
                    self._names[(topic, endpoint)] = (name, fqn)
        return self._names.get(key)

    def verdict(self, topic: str, gid: bytes) -> tuple[str, str]:
        """``('trusted' | 'foreign' | 'unknown', writer)``: ``unknown`` while the graph does not
        know the writer's node yet (the caller holds the message a little and asks again)."""
        known = self._verdicts.get((topic, gid))
        if known is not None:
            return known
        allowed = None if self.allowed is None else self.allowed.get(topic)
        if allowed is None:
            return 'trusted', ''
        found = self.writer(topic, gid)
        if found is None:
            return 'unknown', f'an unidentified writer (GID {gid.hex()})'
        if ANYONE in allowed or found[1] in allowed or (
                found[0] in allowed and namespace_of(found[1]) == self.namespace):
            judged = 'trusted', found[1]
        else:
            judged = 'foreign', found[1]
        self._verdicts[(topic, gid)] = judged
        return judged

    def accepts(self, topic: str, gid: bytes) -> tuple[bool, str]:
        """``(accepted, writer)`` now: an unidentified writer is not accepted."""
        verdict, who = self.verdict(topic, gid)
        if verdict != 'trusted':
            self.rejected[(topic, who)] += 1
        return verdict == 'trusted', who
