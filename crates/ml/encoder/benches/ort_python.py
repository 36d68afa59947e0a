#!/usr/bin/env python3
"""Python ONNX Runtime throughput on an encoder, the counterpart of benches/throughput.rs.

Same model, same kind of pre-processed float input, same intra-op thread count, one session for all
batch sizes; each round times back-to-back session.run calls for about --seconds and reports
frames/s; the median of --rounds rounds is printed. Needs numpy and onnxruntime==1.31.1
(scripts/setup installs both into .local/venv).

  .local/venv/bin/python crates/ml/encoder/benches/ort_python.py [--threads 2] [--batches 1 8 32]

Output, one line per batch: `batch <B> fps <frames per second>`.
"""

import argparse
import os
import statistics
import sys
import time

import numpy as np
import onnxruntime as ort

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "..")


def frames_per_second(session, x, seconds, rounds, clock):
    feed = {session.get_inputs()[0].name: x}
    for _ in range(3):
        session.run(None, feed)
    rates = []
    for _ in range(rounds):
        runs, start = 0, clock()
        while True:
            session.run(None, feed)
            runs += 1
            elapsed = clock() - start
            if elapsed >= seconds:
                break
        rates.append(runs * x.shape[0] / elapsed)
    return statistics.median(rates)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=os.path.join(ROOT, "models", "bundled-dct8-128.onnx"))
    parser.add_argument("--threads", type=int, default=2, help="intra-op threads (default 2)")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 8, 32])
    parser.add_argument("--seconds", type=float, default=1.0, help="length of one round")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--clock", choices=["wall", "cpu"], default="wall",
                        help="time a round by elapsed time or by the process's CPU time")
    args = parser.parse_args()
    options = ort.SessionOptions()
    options.intra_op_num_threads = args.threads
    options.inter_op_num_threads = 1
    session = ort.InferenceSession(args.model, options, providers=["CPUExecutionProvider"])
    _, c, h, w = session.get_inputs()[0].shape
    rng = np.random.default_rng(0)
    for batch in args.batches:
        x = rng.uniform(-1, 1, size=(batch, c, h, w)).astype(np.float32)
        clock = time.perf_counter if args.clock == "wall" else time.process_time
        fps = frames_per_second(session, x, args.seconds, args.rounds, clock)
        print(f"batch {batch} fps {fps:.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
