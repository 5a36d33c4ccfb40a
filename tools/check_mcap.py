#!/usr/bin/env python3
"""Independent check of an fsvd MCAP log with the PyPI `mcap` reader and `mcap-ros2-support`
decoder — no fsvd code involved. Prints per-topic counts and rates, the truth's extremes, and
exits non-zero if any message fails to decode.

    python3 tools/check_mcap.py logs/sim.mcap [--json]
"""
import json
import sys
from collections import defaultdict

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def main() -> int:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    if len(args) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    counts = defaultdict(int)
    first = {}
    last = {}
    truth_max = {"north_m": float("-inf"), "height_m": float("-inf")}
    with open(args[0], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            topic = channel.topic
            counts[topic] += 1
            t = decoded.t_valid_ns
            first.setdefault(topic, t)
            last[topic] = t
            if topic == "/truth/state":
                truth_max["north_m"] = max(truth_max["north_m"], decoded.p_n_m[0])
                truth_max["height_m"] = max(truth_max["height_m"], -decoded.p_n_m[2])
    topics = {}
    for topic, n in sorted(counts.items()):
        span = (last[topic] - first[topic]) * 1e-9
        topics[topic] = {"count": n, "rate_hz": (n - 1) / span if span > 0 else 0.0, "span_s": span}
    report = {"topics": topics, "truth_max": truth_max, "metadata_keys": sorted(metadata.get("fsvd.run", {}).keys())}
    if "--json" in sys.argv:
        print(json.dumps(report))
    else:
        for topic, t in topics.items():
            print(f"{topic:24s} {t['count']:7d} msgs  {t['rate_hz']:7.2f} Hz over {t['span_s']:.2f} s")
        print(f"truth: max north {truth_max['north_m']:.2f} m, max height {truth_max['height_m']:.2f} m")
        print("metadata fsvd.run:", ", ".join(report["metadata_keys"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
