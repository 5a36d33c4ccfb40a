#!/usr/bin/env python3
"""Reads an MCAP log that may have been cut off (a process killed mid-run) or damaged with the
PyPI `mcap` stream reader and `mcap-ros2-support` — no fsvd code — up to its last whole record,
decoding every message it reaches. A message that does not decode is counted per topic and
skipped, and the reading goes on. Prints one JSON object: per-topic counts, the messages
skipped per topic, the last `t_valid_ns` seen, the keys of the run's metadata record as the
data section holds it, whether the file was complete, and how the read ended.

    python3 tools/salvage_mcap.py logs/run/run.mcap
"""
import json
import sys
from collections import defaultdict

from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    counts = defaultdict(int)
    skipped = defaultdict(int)
    schemas, channels, decoders = {}, {}, {}
    factory = DecoderFactory()
    last_t_valid = 0
    metadata_keys = []
    complete = False
    ended = "end of file"
    with open(sys.argv[1], "rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Metadata) and record.name == "fsvd.run" and not metadata_keys:
                    metadata_keys = sorted(record.metadata.keys())
                elif isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    topic = channel.topic if channel else f"(channel id {record.channel_id})"
                    try:
                        schema = schemas[channel.schema_id]
                        decode = decoders.get(channel.id)
                        if decode is None:
                            decode = decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
                        if decode is None:
                            raise ValueError(f"no decoder for encoding {channel.message_encoding}")
                        decoded = decode(record.data)
                    except Exception:  # this message only: the next one may decode
                        skipped[topic] += 1
                        continue
                    counts[topic] += 1
                    last_t_valid = max(last_t_valid, decoded.t_valid_ns)
                elif isinstance(record, Footer):
                    complete = True
        except Exception as e:  # the cut: a record or chunk that was not finished
            ended = f"{type(e).__name__}: {e}"
    print(
        json.dumps(
            {
                "topics": dict(counts),
                "skipped": dict(skipped),
                "last_t_valid_ns": last_t_valid,
                "metadata_keys": metadata_keys,
                "complete": complete,
                "ended": ended,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
