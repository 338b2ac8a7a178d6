"""Packing the per-period messages: the layouts of redlink.messages against one plain struct.

For each joint count n, ``messages.layout(type, shape).pack`` (what the node codec
:mod:`redlink_nodes.wire` packs with: a float64 sequence of at least
``messages.BLOCK_MIN`` entries written as one ``ndarray.tobytes`` block between struct
runs) against the plain implementation measured in the same run: one
:class:`struct.Struct` for the whole message, every float an argument (``*q.tolist()``),
which is what the layouts were before. The bytes are checked equal first.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_wire.py            # --sizes 2 4 7 8 100 1000
"""

from __future__ import annotations

import argparse
import struct
import sys
import timeit
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "ros_pkgs"))

from redlink import messages  # noqa: E402
from redlink_nodes.wire import ENCAPSULATION  # noqa: E402


def plain_struct(msgtype: str, shape: tuple) -> struct.Struct:
    """The whole message as one struct.Struct (every element of every sequence its own code)."""
    b = messages._Builder()
    messages._build(b, msgtype, iter(shape))
    return struct.Struct("".join(b.parts))


def cases(n: int, rng):
    """(name, pack with messages.layout, pack with the plain struct) for the types that carry n floats."""
    nb = messages._string_seq([f"joint{i + 1}" for i in range(n)])
    q, qd, qdd = (rng.normal(size=n) for _ in range(3))
    sec, nsec = 1234, 567_890_123
    out = []
    # (name, type, shape, fields before the arrays, the arrays, then the rest: as layout / as plain)
    for name, msgtype, shape, head, arrays, tail, plain_tail in [
        ("JointState", "sensor_msgs/msg/JointState", (1, len(nb), n, n, n), (sec, nsec, 1, b"", nb), (q, qd, qdd),
         (), ()),
        ("JointTrajectory", "trajectory_msgs/msg/JointTrajectory", (8, len(nb), 1, n, n, n, 0),
         (sec, nsec, 8, b"step:12", nb, 1), (q, qd, qdd), (0, (), 0, 0), (0, 0, 0)),   # no effort, time 0
        ("Float64MultiArray", "std_msgs/msg/Float64MultiArray", (1, 6, n), (1, 6, b"joint", n, n, 0), (q,),
         (), ()),
    ]:
        ours, plain = messages.layout(msgtype, shape).pack, plain_struct(msgtype, shape).pack
        out.append((name,
                    lambda ours=ours, a=arrays, h=head, t=tail: ours(
                        ENCAPSULATION, *h, *[x for v in a for x in (len(v), v)], *t),
                    lambda plain=plain, a=arrays, h=head, t=plain_tail: plain(
                        ENCAPSULATION, *h, *[x for v in a for x in (len(v), *v.tolist())], *t)))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[2, 4, 7, 8, 100, 1000])
    ap.add_argument("--number", type=int, default=2000)
    ap.add_argument("--block-min", type=int, default=None, help="try another messages.BLOCK_MIN")
    args = ap.parse_args()
    if args.block_min is not None:
        messages.BLOCK_MIN = args.block_min
    rng = np.random.default_rng(1)
    print(f"µs per message (best of 5 x {args.number}); BLOCK_MIN = {messages.BLOCK_MIN}")
    print(f"{'type':<18} {'n':>5} {'plain struct':>13} {'wire':>8} {'wire / plain':>13}")
    for n in args.sizes:
        for name, ours, plain in cases(n, rng):
            assert ours() == plain(), (name, n)
            t_plain, t_ours = [], []
            for _ in range(5):          # interleaved, so a busy spell hits both
                t_plain.append(timeit.timeit(plain, number=args.number))
                t_ours.append(timeit.timeit(ours, number=args.number))
            a, b = min(t_plain) / args.number * 1e6, min(t_ours) / args.number * 1e6
            print(f"{name:<18} {n:>5} {a:>13.2f} {b:>8.2f} {b / a:>13.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
