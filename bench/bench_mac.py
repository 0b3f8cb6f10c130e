#!/usr/bin/env python3
"""What a message's MAC costs (acc_common.trust): microseconds to sign and to verify a message
of the graph's sizes (verified anew, and known: the same bytes at a second subscription of the
process), against copying its bytes (the least any trailer costs), interleaved rounds, medians.
Usage: bench/bench_mac.py [--repeat N]; nothing is asserted."""

from __future__ import annotations

import argparse
import statistics
import time

from acc_common.trust import MessageKey

SIZES = (76, 188, 420)  # a torque command, a labelled state, a large state [bytes]


def per_call_us(fn, n: int = 20000) -> float:
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=5)
    opts = parser.parse_args()
    key = MessageKey(bytes(range(32)))
    topic = '/vehicle_sim/state'
    cases = {}
    for size in SIZES:
        payload = bytes(size)
        signed = key.sign(topic, payload)
        cases[f'{size} B: copy (baseline)'] = lambda p=payload: p + b'x'
        cases[f'{size} B: sign'] = lambda p=payload: key.sign(topic, p)
        # a consumer in another process: the bytes not verified before (its memory of
        # verified messages emptied each call, which costs about 0.05 us)
        taker = MessageKey(bytes(range(32)))
        cases[f'{size} B: verify'] = lambda d=signed, k=taker: (k._known.clear(),
                                                               k.verify(topic, d))
        # a second subscription of the same process: the bytes already verified
        cases[f'{size} B: verify, known'] = lambda d=signed: key.verify(topic, d)
    got: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(opts.repeat):  # interleaved: every case once per round
        for name, fn in cases.items():
            got[name].append(per_call_us(fn))
    print(f'{opts.repeat} interleaved rounds of 20,000 calls, medians')
    print('| case | us a call | / copy |')
    print('|---|---|---|')
    for name in cases:
        base = statistics.median(got[f'{name.split(":")[0]}: copy (baseline)'])
        med = statistics.median(got[name])
        print(f'| {name} | {med:.2f} | {med / base:.1f} |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
