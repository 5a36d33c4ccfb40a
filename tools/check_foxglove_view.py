#!/usr/bin/env python3
"""Independent check of a log exported for Foxglove (`fsvd export foxglove`) with the PyPI
readers alone — `mcap`, `mcap-protobuf-support` for the well-known schemas, `mcap-ros2-support`
for the contract's channels, `json` for the error channels — no fsvd code involved. Prints per
channel its schema, encoding and count, and every LocationFix as [stamp_ns, lat, lon, alt];
exits non-zero if any message fails to decode.

    python3 tools/check_foxglove_view.py VIEW.mcap [--json]
"""
import json
import sys
from collections import defaultdict

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory


def main() -> int:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    if len(args) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    channels = {}
    counts = defaultdict(int)
    fixes = defaultdict(list)
    with open(args[0], "rb") as f:
        reader = make_reader(f, decoder_factories=[ProtobufDecoderFactory(), Ros2DecoderFactory()])
        for schema, channel, message in reader.iter_messages():
            channels[channel.topic] = {
                "schema": schema.name if schema else None,
                "schema_encoding": schema.encoding if schema else None,
                "encoding": channel.message_encoding,
            }
            counts[channel.topic] += 1
            if channel.message_encoding == "json":
                json.loads(message.data)
        # Everything else through the decoder factories, as a viewer decodes it.
        f.seek(0)
        reader = make_reader(f, decoder_factories=[ProtobufDecoderFactory(), Ros2DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(
            topics=[t for t, c in channels.items() if c["encoding"] != "json"]
        ):
            if schema.name == "foxglove.LocationFix":
                stamp = decoded.timestamp.seconds * 1_000_000_000 + decoded.timestamp.nanos
                fixes[channel.topic].append([stamp, decoded.latitude, decoded.longitude, decoded.altitude])
    for topic in channels:
        channels[topic]["count"] = counts[topic]
    result = {"channels": channels, "fixes": fixes}
    if "--json" in sys.argv:
        print(json.dumps(result))
    else:
        for topic, c in sorted(channels.items()):
            print(f"{topic:<28} {c['count']:>7}  {c['schema']} ({c['encoding']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
