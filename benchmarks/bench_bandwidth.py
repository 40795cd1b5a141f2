r"""Network traffic of the node graph per step, per batch and per training, in both modes.

Computed from the protocol's own messages (``stl_pi2_ros.graph.bandwidth``), not measured::

    python benchmarks/bench_bandwidth.py [--samples 100] [--steps 1000] [--robots 3]
                                         [--iterations 50] [--step-ms 2.0]

The defaults are the paper's sizes (B = 101 rollouts, T = 1000 steps, three robots, K = 50)
and the lockstep time per step measured on the development machine (about 2 ms).

``--compare RUN_DIR/logs/bridge_traffic.txt`` (written by ``tools/netns_graph.sh
--keep-logs``) puts the bytes each node sent through its bridge port beside the estimate for
a training of the same ``--samples`` and ``--iterations`` (central mode)::

    sudo -E env PATH="$PATH" tools/netns_graph.sh --out runs/bw --iterations 1 \
        --samples 100 --keep-logs -- -p record_every:=-1
    python benchmarks/bench_bandwidth.py --iterations 1 --compare runs/bw/logs/bridge_traffic.txt
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stl_pi2_ros.graph.bandwidth import report, sent_by, training_flows  # noqa: E402


def compare(path: Path, N: int, T: int, K: int) -> str:
    """Measured bytes sent per node (veth RX counters) against the estimate."""
    sent = {}
    for block in re.split(r"\n(?=\S+ \d+\.\d+\.\d+\.\d+ v\d+\n)", path.read_text()):
        role = block.split()[0]
        rx = re.search(r"RX:.*\n\s+(\d+)\s+(\d+)", block)
        sent[role] = int(rx.group(1))
    robots = [r for r in sent if r not in ("simulator", "learner")]
    batches = training_flows("central", N, T, len(robots), K)
    rows = [("simulator", sent["simulator"], sent_by(batches, "simulator", 14)),
            (f"{len(robots)} controllers", sum(sent[r] for r in robots),
             sent_by(batches, "each controller", 14)),
            ("learner", sent["learner"], sent_by(batches, "learner", 14))]
    lines = ["| node | sent, measured | estimated | measured / estimated |",
             "| --- | --- | --- | --- |"]
    lines += [f"| {who} | {m / 1e6:.2f} MB | {e / 1e6:.2f} MB | {m / e:.3f} |"
              for who, m, e in rows]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100, help="N (B = N + 1)")
    ap.add_argument("--steps", type=int, default=1000, help="T")
    ap.add_argument("--robots", type=int, default=3, help="R")
    ap.add_argument("--iterations", type=int, default=50, help="K")
    ap.add_argument("--step-ms", type=float, default=2.0, help="lockstep ms per step")
    ap.add_argument("--compare", type=Path, metavar="BRIDGE_TRAFFIC_TXT",
                    help="measured counters from tools/netns_graph.sh --keep-logs")
    a = ap.parse_args(argv)
    if a.compare is not None:
        print(compare(a.compare, a.samples, a.steps, a.iterations))
        return 0
    print(report(N=a.samples, T=a.steps, R=a.robots, K=a.iterations, step_ms=a.step_ms))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
