#!/usr/bin/env python3
"""Reads an MCAP log that may have been cut off (a process killed mid-run) with the PyPI
`mcap` stream reader and `mcap-ros2-support` — no fsvd code — up to its last whole record,
decoding every message it reaches. Prints one JSON object: per-topic counts, the last
`t_valid_ns` seen, whether the file was complete, and how the read ended.

    python3 tools/salvage_mcap.py logs/run/run.mcap
"""
import json
import sys
from collections import defaultdict

from mcap.records import Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    counts = defaultdict(int)
    schemas, channels, decoders = {}, {}, {}
    factory = DecoderFactory()
    last_t_valid = 0
    complete = False
    ended = "end of file"
    with open(sys.argv[1], "rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels[record.channel_id]
                    schema = schemas[channel.schema_id]
                    decode = decoders.get(schema.id)
                    if decode is None:
                        decode = decoders[schema.id] = factory.decoder_for(channel.message_encoding, schema)
                    decoded = decode(record.data)
                    counts[channel.topic] += 1
                    last_t_valid = max(last_t_valid, decoded.t_valid_ns)
                elif isinstance(record, Footer):
                    complete = True
        except Exception as e:  # the cut: a record or chunk that was not finished
            ended = f"{type(e).__name__}: {e}"
    print(json.dumps({"topics": dict(counts), "last_t_valid_ns": last_t_valid, "complete": complete, "ended": ended}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
