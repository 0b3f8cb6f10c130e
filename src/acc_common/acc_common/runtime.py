"""Running a node as its own process: loopback DDS, executor choice, clean shutdown."""

from __future__ import annotations

import faulthandler
import os
import signal
import sys
import tempfile
from typing import Callable, Sequence

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.task import Future

from acc_common.config import ConfigError

EXECUTORS = ('events', 'single')


#: Participants on this host that discovery reaches (see :func:`localhost_peers_profile`).
LOCAL_PARTICIPANTS = 32
#: How often a reliable writer with unacknowledged messages sends a heartbeat, so a reader
#: asks again for what it missed (Fast DDS's default is 3 s) [s].
HEARTBEAT_PERIOD_S = 0.1


#: ``ACC_DDS_TRANSPORT``: how user data travels between the processes of this host (the
#: first is the default).
TRANSPORTS = ('udp', 'shm')


def localhost_peers_profile(domain_id: int, participants: int = LOCAL_PARTICIPANTS,
                            transport: str = TRANSPORTS[0]) -> str:
    """A Fast DDS XML profile that keeps discovery on 127.0.0.1 and repairs losses quickly.

    - Initial peers: the metatraffic unicast port of each of the first ``participants``
      participant ids (``7400 + 250 d + 10 + 2 p``) on 127.0.0.1, so every participant
      announces itself to every local id explicitly.
    - Metatraffic unicast locator 127.0.0.1.  rmw_fastrtps's LOCALHOST mode leaves the
      participant's discovery locators to Fast DDS, which announces the machine's network
      addresses (here 192.0.2.2 of eth0), not loopback; discovery traffic then went to that
      address, and 3 of 10 graph starts on this machine had readers that never matched the
      writers of a whole process (asymmetric discovery).  With discovery on 127.0.0.1,
      16 of 16 started.
    - Data writers send a heartbeat every ``HEARTBEAT_PERIOD_S`` while a reader has not
      acknowledged everything, so a reader asks again for what it missed within 0.1 s rather
      than Fast DDS's 3 s: with 3 s a sample the supervisor missed came more than its 2 s
      wait too late, and it went to FAULT (1 of 5 hung-controller drives).
    - ``transport='udp'`` (the default): user data over UDP on 127.0.0.1 only, no shared
      memory.  Fast DDS's shared-memory transport is not robust to a peer stopped or killed in
      the middle of an operation (its port can stay locked or corrupt, and a surviving process
      may hang when it writes to it or shuts down: eProsima/Fast-DDS#1144, #5469; seen here
      twice, a node hung at shutdown after a peer was SIGKILLed), and UDP on loopback costs
      nothing measurable here (reference drive, a process per node: 19.34 s against 19.57 s,
      medians of 4 interleaved runs; bench/bench_drive.py).  ``'shm'`` keeps Fast DDS's own
      locators (shared memory between processes).  Neither
      ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4`` nor a transport of the profile's takes effect here
      (rmw_fastrtps's LOCALHOST range installs its own shared-memory and UDP transports;
      shared memory stayed mapped in every process, checked in /proc/PID/maps): the
      participant's default unicast locator does.
    """
    if transport not in TRANSPORTS:
        raise ValueError(f'unknown DDS transport {transport!r}; choose one of {TRANSPORTS}')
    ports = [7400 + 250 * domain_id + 10 + 2 * p for p in range(participants)]
    loopback = ('          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>')
    peers = '\n'.join(f'          <locator><udpv4><address>127.0.0.1</address><port>{port}'
                      f'</port></udpv4></locator>' for port in ports)
    user_data = ''
    if transport == 'udp':  # user data to a UDP locator on 127.0.0.1 (the port: Fast DDS's)
        user_data = (f'        <defaultUnicastLocatorList>\n{loopback}\n'
                     '        </defaultUnicastLocatorList>\n')
    return ('<?xml version="1.0" encoding="UTF-8" ?>\n'
            '<dds xmlns="http://www.eprosima.com">\n  <profiles>\n'
            '    <participant profile_name="acc_localhost_peers" is_default_profile="true">\n'
            '      <rtps>\n'
            f'{user_data}'
            '        <builtin>\n'
            f'          <metatrafficUnicastLocatorList>\n{loopback}\n'
            '          </metatrafficUnicastLocatorList>\n'
            '          <initialPeersList>\n'
            f'{peers}\n'
            '          </initialPeersList>\n        </builtin>\n      </rtps>\n'
            '    </participant>\n'
            '    <data_writer profile_name="acc_writer" is_default_profile="true">\n'
            '      <times>\n        <heartbeat_period><sec>0</sec>'
            f'<nanosec>{int(HEARTBEAT_PERIOD_S * 1e9)}</nanosec></heartbeat_period>\n'
            '      </times>\n    </data_writer>\n'
            '  </profiles>\n</dds>\n')


def ensure_loopback() -> None:
    """Keep DDS discovery on this host (on 127.0.0.1), and let it reach every participant.

    Sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless the user chose a range on purpose,
    and, for localhost discovery with Fast DDS and no profile of the user's, points
    ``FASTDDS_DEFAULT_PROFILES_FILE`` at :func:`localhost_peers_profile` for the domain.
    Child processes inherit both.  Call before ``rclpy.init``.
    """
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if (os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] != 'LOCALHOST'
            or os.environ.get('FASTDDS_DEFAULT_PROFILES_FILE')
            or os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') != 'rmw_fastrtps_cpp'):
        return
    domain = int(os.environ.get('ROS_DOMAIN_ID') or 0)
    transport = os.environ.get('ACC_DDS_TRANSPORT', TRANSPORTS[0])
    folder = os.path.join(tempfile.gettempdir(), f'acc-stack-{os.getuid()}')
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, f'fastdds_localhost_domain{domain}_{transport}.xml')
    text = localhost_peers_profile(domain, transport=transport)
    if not os.path.exists(path) or open(path, encoding='utf-8').read() != text:
        tmp = f'{path}.{os.getpid()}'
        with open(tmp, 'w', encoding='utf-8') as handle:
            handle.write(text)
        os.replace(tmp, path)
    os.environ['FASTDDS_DEFAULT_PROFILES_FILE'] = path


def shm_files_of(pids: Sequence[str | int] | None = None) -> set[str]:
    """Names of /dev/shm files that the processes ``pids`` (all of this machine's by default)
    have mapped or open."""
    names: set[str] = set()
    for pid in (filter(str.isdigit, os.listdir('/proc')) if pids is None else map(str, pids)):
        try:
            with open(f'/proc/{pid}/maps', encoding='utf-8', errors='replace') as maps:
                for line in maps:
                    at = line.find('/dev/shm/')
                    if at >= 0:
                        names.add(line[at + 9:].split()[0])
            for fd in os.listdir(f'/proc/{pid}/fd'):
                target = os.readlink(f'/proc/{pid}/fd/{fd}')
                if target.startswith('/dev/shm/'):
                    names.add(target[9:].split()[0])
        except OSError:  # the process ended, or is not ours to read
            continue
    return names


def clean_stale_shm(min_age_s: float = 30.0, folder: str = '/dev/shm',
                    only: set[str] | None = None) -> list[str]:
    """Remove Fast DDS shared-memory files that no living process maps or holds open.

    A process killed without cleanup (SIGKILL, a crash) leaves its segments, port files and
    port mutexes behind, and new participants reuse the port files; this session saw endpoint
    matching between processes fail at random as they piled up.  Only files older than
    ``min_age_s`` are considered, so a participant between creating a file and mapping it is
    never touched; ``only`` limits the candidates to these names (the files of a process that
    was just killed: read them with :func:`shm_files_of` before the kill, then clean with
    ``min_age_s=0``).  Returns the names removed.  Linux only (reads /proc); elsewhere a no-op.
    """
    import time
    if not os.path.isdir(folder) or not os.path.isdir('/proc/self'):
        return []
    candidates = [n for n in os.listdir(folder)
                  if (n.startswith('fastdds_') or n.startswith('sem.fastdds_'))
                  and (only is None or n in only)]
    if not candidates:
        return []
    mapped = shm_files_of()
    now = time.time()
    removed = []
    for name in candidates:
        path = os.path.join(folder, name)
        try:
            if name in mapped or now - os.stat(path).st_mtime < min_age_s:
                continue
            os.unlink(path)
            removed.append(name)
        except OSError:
            continue
    return removed


def make_executor(kind: str | None = None, context: rclpy.context.Context | None = None):
    """An executor by name: ``events`` (rclpy's EventsExecutor) or ``single``."""
    kind = kind or os.environ.get('ACC_EXECUTOR', 'events')
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    raise ValueError(f'unknown executor {kind!r}; choose one of {EXECUTORS}')


def spin_until(executor, future: Future, slice_s: float = 0.2) -> None:
    """Spin until ``future`` is done or the context is shut down (Ctrl-C, SIGTERM).

    Spins in slices: rclpy 9's EventsExecutor neither returns from ``spin()`` nor from an
    unbounded ``spin_until_future_complete`` when the context is shut down (measured here), but
    a bounded call does.
    """
    while not future.done() and executor.context.ok():
        executor.spin_until_future_complete(future, timeout_sec=slice_s)


def _shutting_down(context, wait_s: float = 1.0) -> bool:
    """The context is shut down, or is within ``wait_s``: rclpy's signal handler shuts it
    down from another thread, so the executor can raise just before ``ok()`` turns False
    (seen in CI: SIGINT, then the pybind error, with the context still ok for a moment)."""
    import time
    deadline = time.monotonic() + wait_s
    while context.ok():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


#: How long a node may take to leave (report, acknowledgements, rclpy's teardown); under
#: acc-run's SIGINT grace of 10 s.  See :func:`tear_down`.
TEARDOWN_LIMIT_S = 8.0
#: The first line faulthandler writes when the limit is reached.
TEARDOWN_MARK = 'Timeout ('


def run_node(factory: Callable[[], 'rclpy.node.Node'], args: Sequence[str] | None = None) -> int:
    """Init rclpy, build the node, spin until shutdown (Ctrl-C, SIGTERM or the node's wish).

    A node that ends by itself (the simulator, at the end of a drive) has a ``done`` future; the
    others spin until the context is shut down.  Returns the process exit code: the node's
    ``exit_code`` attribute if it has one, 0 after a clean shutdown, 2 when the node refused its
    configuration.
    """
    ensure_loopback()
    # SIGUSR1 prints every thread's stack to the log: acc-run sends it to a node that does
    # not stop when asked, before it kills it, so the log says where it hung
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    rclpy.init(args=list(args) if args is not None else None)
    node = None
    executor = None
    code = 0
    try:
        try:
            node = factory()
            from acc_common.params import refuse_unknown_parameters
            refuse_unknown_parameters(node)
            lock = getattr(node, 'lock_parameters', None)
            if lock is not None:  # built: from now on no parameter changes from outside
                lock()
        except (ConfigError, ParameterException) as err:
            print(f'[FATAL] refused configuration: {err}', file=sys.stderr)
            return 2
        executor = make_executor()
        executor.add_node(node)
        done = getattr(node, 'done', None)
        if done is None:  # a controller or a recorder: with the drive, or at Ctrl-C
            ends = getattr(node, 'exit_with_drive', False) and getattr(node, 'drive_end', None)
            done = ends() if ends else Future()
        spin_until(executor, done)
        code = getattr(node, 'exit_code', 0)
    except (KeyboardInterrupt, ExternalShutdownException):
        code = getattr(node, 'exit_code', 0) if node is not None else 0
    except Exception:  # noqa: BLE001
        # A signal shuts the context down under a running callback; rclpy then raises from
        # the executor (a publish on an invalid context, or a pybind conversion error, seen
        # here). That is the shutdown we asked for, not a failure; anything else is.
        if node is not None and _shutting_down(node.context):
            code = getattr(node, 'exit_code', 0)
        else:
            raise
    finally:
        if node is not None:
            tear_down(node, executor)
        if rclpy.ok():
            rclpy.shutdown()
        faulthandler.cancel_dump_traceback_later()
    return code


def tear_down(node: 'rclpy.node.Node', executor) -> None:
    """Take the node off its executor, then destroy it (a counting node writes its report
    first), within ``TEARDOWN_LIMIT_S``.

    The order is rclpy's own (``rclpy.spin`` removes the node before anyone destroys it).  Even
    so, rclpy 9.1 with Fast DDS can hang for good while destroying the entities of a node whose
    peer was just killed (seen in CI: the supervisor, after its report, stuck in an event
    handler's ``__exit__`` for 15 s, until SIGKILL).  The limit is kept by faulthandler's own
    thread, which needs no GIL: it dumps every thread's stack into the log, under a line
    ``Timeout (h:mm:ss)!``, and exits with code 1.  acc-run tells that apart (``TEARDOWN_MARK``).
    """
    faulthandler.dump_traceback_later(TEARDOWN_LIMIT_S, exit=True)
    try:
        if executor is not None:
            executor.remove_node(node)
    finally:
        node.destroy_node()
