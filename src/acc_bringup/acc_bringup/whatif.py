"""``acc-whatif``: re-run a node against a recording's inputs with other parameters.

Open loop, in lockstep and faster than real time: for every sample of the recording, the
recorded inputs of the node are published (serialized, as recorded) and the node's answer for
that sample is awaited before the next one.  The node starts from the parameters the drive ran
with (stored in the recording by the recorder) with the overrides given here.  The output is a
new recording: the original inputs plus the node's new outputs in place of the recorded ones,
ready for ``acc-analyze --compare``.

Closed loop (``--closed-loop``): the recorded lead vehicle and road (the scenario acc-run stored
in the recording) are driven again through the whole graph, each node starting from its recorded
parameters, with the overrides applied to ``--node``; the ego loop runs with the new parameters.
The result is an ordinary acc-run output directory with its recording.

Usage::

    acc-whatif RECORDING --node rls_monitor -p forgetting_factor:=0.99 --out DIR
    acc-whatif RECORDING --node adaptive_inner -p "gamma:=[25.0, 2.5, 0.1, 0.001, 25.0]"
    acc-whatif RECORDING --closed-loop --node adaptive_inner -p kv_inner:=3.0 --out DIR
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import yaml

from acc_common.config import ConfigError
from mcap.reader import make_reader

from acc_recordings.bag import BagWriter, RecordingError, stamp_reader
from acc_bringup.graph import REGISTRY, WHATIF_NODES
from acc_recordings.recording import (RecordingReadError, check_mcap, mcap_path,
                                   recorded_parameters)

#: Parameters of the drive that are wiring, not tuning: not carried into the what-if.
_WIRING = {'use_sim_time', 'report_path', 'key_file'}


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``["name:=value", ...]`` with YAML values (as ``--ros-args -p``)."""
    out = {}
    for item in items:
        name, sep, value = item.partition(':=')
        if not sep or not name:
            raise ValueError(f'expected NAME:=VALUE, got {item!r}')
        out[name] = yaml.safe_load(value)
    return out


def load_raw(path: Path) -> tuple[dict[str, list], dict[str, Any]]:
    """Raw messages per topic in file order, and the channels' schema/metadata."""
    by_topic: dict[str, list] = {}
    info: dict[str, Any] = {}
    with open(path, 'rb') as handle:
        for schema, channel, message in make_reader(handle).iter_messages():
            by_topic.setdefault(channel.topic, []).append(message)
            info.setdefault(channel.topic, (schema, channel))
    return by_topic, info


def run_whatif(recording: str | Path, node_name: str, overrides: dict[str, Any],
               out_dir: Path, timeout_s: float = 10.0, quiet: bool = True) -> dict[str, Any]:
    """Drive ``node_name`` with the recorded inputs; write the new recording to ``out_dir``.

    The node's topics are those its recorded parameters give it (``cls.io``): a supervised
    drive's inner loop requests instead of commanding, its banked RLS joins the powertrain
    status."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from acc_common.graph_topics import GRAPH_TOPICS, message_class
    from acc_common import topics as T
    from acc_common.runtime import ensure_loopback, make_executor

    ensure_loopback()
    if node_name not in WHATIF_NODES:
        raise ValueError(f'acc-whatif drives one of {WHATIF_NODES}, not {node_name!r}')
    cls = REGISTRY[node_name].cls
    source = mcap_path(recording)
    params = {k: v for k, v in recorded_parameters(source).get(node_name, {}).items()
              if k not in _WIRING}
    params.update(overrides)
    raw, channels = load_raw(source)
    recorded_io = cls.io(params)
    inputs, outputs = list(recorded_io[0]), list(recorded_io[1])
    missing = [t for t in inputs if t not in raw]
    if missing:
        raise RecordingReadError(f'{source} has no {missing}: cannot drive {node_name}')
    # Inputs grouped by sample stamp, in stamp order.
    samples: dict[int, list] = {}
    for topic in inputs:
        read = stamp_reader(GRAPH_TOPICS[topic])
        assert read is not None, f'{topic}: a graph topic has a stamp'
        for message in raw[topic]:
            samples.setdefault(read(message.data), []).append((topic, message.data))
    stamps = sorted(samples)

    ctx = Context()
    rclpy.init(context=ctx)
    executor = make_executor(context=ctx)
    try:
        # the node's inputs come from the recording, published by this tool's own driver
        # and signed with a key of this re-run's own (acc_common.trust)
        from acc_common.trust import drive_key
        key_file, key = drive_key()
        params = {**params, 'trusted_writers': '*', 'key_file': str(key_file)}
        node = cls(context=ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in params.items()])
        driver = rclpy.create_node('whatif_driver', context=ctx)
        pubs = {t: driver.create_publisher(message_class(GRAPH_TOPICS[t]), t, T.SAMPLE_QOS)
                for t in inputs}
        answers: dict[str, list] = {t: [] for t in outputs}
        readers = {t: stamp_reader(GRAPH_TOPICS[t]) for t in outputs}
        def answer(data: bytes, t: str) -> None:
            payload = key.verify(t, data)  # what the node signed: only its answers count
            if payload is not None:
                answers[t].append(payload)
        for t in outputs:
            driver.create_subscription(message_class(GRAPH_TOPICS[t]), t,
                                       lambda data, t=t: answer(data, t), T.SAMPLE_QOS,
                                       raw=True)
        executor.add_node(node)
        executor.add_node(driver)
        deadline = time.monotonic() + timeout_s
        while not all(p.get_subscription_count() >= 1 for p in pubs.values()) or not all(
                driver.count_publishers(t) >= 1 for t in outputs):
            if time.monotonic() > deadline:
                raise RuntimeError(f'{node_name} did not connect within {timeout_s} s')
            executor.spin_once(timeout_sec=0.02)
        start = time.perf_counter()
        from acc_common.progress import seconds_bar
        shown = seconds_bar((stamps[-1] - stamps[0]) * 1e-9 if stamps else 0.0,
                            f'acc-whatif: {node_name} re-run', quiet)
        for i, stamp in enumerate(stamps):
            shown.update_to((stamp - stamps[0]) * 1e-9)
            for topic, data in samples[stamp]:
                pubs[topic].publish(key.sign(pubs[topic].topic_name, data))
            deadline = time.monotonic() + timeout_s
            while any(len(answers[t]) <= i for t in outputs):
                if time.monotonic() > deadline:
                    raise RuntimeError(f'{node_name} gave no answer for t={stamp * 1e-9:.3f} s')
                executor.spin_once(timeout_sec=0.01)
        wall = time.perf_counter() - start
        shown.close()
        node.destroy_node()
        driver.destroy_node()
    finally:
        executor.shutdown()
        ctx.try_shutdown()

    # New recording: everything recorded, with the node's outputs replaced by the new ones.
    writer = BagWriter(out_dir)
    for topic, messages in raw.items():
        schema, channel = channels[topic]
        qos = yaml.safe_load(channel.metadata.get('offered_qos_profiles') or '[]') or []
        record = writer.add_topic(topic, schema.name, qos,
                                  channel.metadata.get('topic_type_hash', ''),
                                  definition=schema.data.decode('utf-8'))
        if topic in outputs:
            read = readers[topic]
            assert read is not None, f'{topic}: a graph topic has a stamp'
            for data in answers[topic]:
                stamp = read(data)
                writer.write(record, stamp, stamp, data)
        else:
            for message in messages:
                writer.write(record, message.log_time, message.publish_time, message.data)
    writer.add_metadata('acc_stack/parameters', {
        **{n: yaml.safe_dump(v) for n, v in recorded_parameters(source).items()},
        node_name: yaml.safe_dump({**params})})
    writer.add_metadata('acc_stack/whatif', {'source': str(source), 'node': node_name,
                                             'overrides': yaml.safe_dump(overrides)})
    writer.close()
    return {'samples': len(stamps), 'wall_time_s': wall, 'path': str(writer.path),
            'parameters': params}


def run_closed_loop(recording: str | Path, node_name: str, overrides: dict[str, Any],
                    out_dir: Path, in_process: bool = True, quiet: bool = False) -> int:
    """Drive the recorded scenario again through the graph with ``overrides`` on one node."""
    from acc_recordings.recording import recorded_scenario
    from acc_bringup.run import Run, build_parser
    source = mcap_path(recording)
    scenario = recorded_scenario(source)
    if scenario is None:
        raise RecordingReadError(f'{source} holds no scenario (recorded before acc-run stored '
                                 'one, or not by acc-run): a closed-loop what-if needs it')
    work = Path(out_dir).with_name(Path(out_dir).name + '-inputs')
    work.mkdir(parents=True, exist_ok=True)
    scenario_file = work / f'{scenario["name"]}.yaml'
    scenario_file.write_text(scenario['yaml'], encoding='utf-8')
    recorded = recorded_parameters(source)
    params = {node: {'ros__parameters': {k: v for k, v in values.items()
                                         if k not in _WIRING and not (node == 'vehicle_sim')}}
              for node, values in recorded.items()}
    params.setdefault(node_name, {'ros__parameters': {}})['ros__parameters'].update(overrides)
    params_file = work / 'params.yaml'
    params_file.write_text(yaml.safe_dump(params, sort_keys=False), encoding='utf-8')
    argv = ['--scenario', str(scenario_file), '--params', str(params_file), '--out',
            str(out_dir), '--duration', scenario['duration_s']]
    if in_process:
        argv.append('--in-process')
    if 'safety_supervisor' in recorded:  # the recorded drive was supervised: so is this one
        argv.append('--supervisor')
    if quiet:  # acc-run's own: its summary only, no bar of the drive
        argv.append('--quiet')
    return Run(build_parser().parse_args(argv)).execute()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='acc-whatif', description=__doc__.splitlines()[0])
    parser.add_argument('recording', help='bag directory or .mcap file')
    parser.add_argument('--closed-loop', action='store_true',
                        help='drive the recorded scenario again through the whole graph')
    parser.add_argument('--node', required=True, choices=sorted(WHATIF_NODES))
    parser.add_argument('-p', '--param', action='append', default=[], metavar='NAME:=VALUE',
                        help='parameter override, repeatable')
    parser.add_argument('--out', type=Path, required=True, help='bag directory to create')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')
    args = parser.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    try:
        overrides = parse_overrides(args.param)
        from acc_bringup.graph import check_parameter_names
        check_parameter_names(args.node, overrides)
        check_mcap(args.recording)  # a bad file is one line, before anything starts
        from acc_recordings.platoon_recording import is_platoon_recording
        if is_platoon_recording(args.recording):  # its nodes are /car<i>/...: another graph
            raise ConfigError(f'{args.recording} holds a platoon: acc-whatif re-runs one '
                              'vehicle\'s drive (drive the platoon again with acc-run '
                              '--platoon and --params)')
        if args.closed_loop:  # acc-run's own: a domain of its own
            return run_closed_loop(args.recording, args.node, overrides, args.out,
                                   quiet=args.quiet)
        from acc_common.bus import own_domain
        with own_domain():  # the re-run's node on a bus of its own
            result = run_whatif(args.recording, args.node, overrides, args.out,
                                quiet=args.quiet)
    except (ConfigError, ValueError, RecordingError, RecordingReadError, RuntimeError,
            yaml.YAMLError, OSError) as err:
        print(f'acc-whatif: {err}', file=sys.stderr)
        return 2
    print(f'acc-whatif: {args.node} re-run on {result["samples"]} samples in '
          f'{result["wall_time_s"]:.2f} s with {overrides or "the recorded parameters"}; '
          f'new recording {result["path"]}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
