#!/usr/bin/env python3
"""A Foxglove WebSocket client for checking `fsvd bridge --foxglove`, on the PyPI `websockets`
package, protobuf decoded from the schema the server advertises — no fsvd code involved. It
speaks the Foxglove WebSocket protocol as the Foxglove SDK's server names it, `foxglove.sdk.v1`:
the protocol first published as `foxglove.websocket.v1`, the same messages under a new name.

    python3 tools/foxglove_ws_client.py --port P --topic /foxglove/fix/fsvd --seconds 5
        subscribes to the topic and prints one JSON object: what was advertised (topic →
        encoding, schema name, schema encoding) and every LocationFix received as
        [stamp_ns, lat, lon, alt].
    python3 tools/foxglove_ws_client.py --port P --all --seconds 100
        the same for every channel (what a layout of every panel asks for), counting them.
    python3 tools/foxglove_ws_client.py --port P --stall 6
        subscribes to every channel, reads for a second, stops reading for 6 s (the server
        sees a client whose socket fills), then reads until the server closes; prints the
        messages received per topic and the sequence numbers of /estimate/fsvd it never got.

It waits up to --connect-timeout seconds for the server to start listening.
"""
import argparse
import base64
import json
import socket
import struct
import sys
import time

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

PROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


def small_socket(port):
    """A socket with a small receive buffer, connected: a stalled client's window closes soon,
    rather than after megabytes of kernel buffering."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 64 * 1024)
    try:
        sock.connect(("127.0.0.1", port))
    except OSError:
        sock.close()
        raise
    return sock


def open_connection(port, timeout):
    deadline = time.monotonic() + timeout
    while True:
        try:
            # max_queue: frames the library buffers before it stops reading the socket, so a
            # client that stops calling recv() does push back on the server.
            return connect(f"ws://127.0.0.1:{port}", subprotocols=[PROTOCOL], max_size=None, max_queue=16, sock=small_socket(port))
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def protobuf_class(channel):
    """The message class of a protobuf channel, from the FileDescriptorSet it was advertised with."""
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"])).file
    pool = descriptor_pool.DescriptorPool()
    pending = list(files)
    while pending:
        added = []
        for f in pending:
            try:
                pool.Add(f)
                added.append(f)
            except (TypeError, KeyError):
                pass  # its dependencies first
        if not added:
            raise ValueError(f"{channel['topic']}: schema files do not resolve")
        pending = [f for f in pending if f not in added]
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--topic")
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--all", action="store_true", help="subscribe to every channel")
    p.add_argument("--stall", type=float)
    p.add_argument("--connect-timeout", type=float, default=60.0)
    a = p.parse_args()

    with open_connection(a.port, a.connect_timeout) as ws:
        out = session(ws, a)
    print(json.dumps(out))
    return 0


def session(ws, a):
    out = {"protocol": ws.subprotocol, "advertised": {}, "fixes": [], "received": {}, "estimate_seq_missing": 0}
    channels = {}
    subscriptions = {}
    wanted = a.topic
    seqs = []
    stalled = False

    def subscribe(channel):
        sid = len(subscriptions) + 1
        subscriptions[sid] = channel
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sid, "channelId": channel["id"]}]}))

    subscribed_at = None
    try:
        while True:
            now = time.monotonic()
            # Reading for --seconds; after a stall, until the server closes (or 30 s more).
            limit = a.seconds if a.stall is None else 1.0 + a.stall + 30.0
            if subscribed_at is not None and now > subscribed_at + limit:
                break
            if subscribed_at is not None and a.stall is not None and not stalled and now > subscribed_at + 1.0:
                stalled = True
                time.sleep(a.stall)
            try:
                raw = ws.recv(timeout=1.0)
            except TimeoutError:
                continue
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg.get("op") == "advertise":
                    for ch in msg["channels"]:
                        channels[ch["id"]] = ch
                        out["advertised"][ch["topic"]] = {
                            "encoding": ch["encoding"],
                            "schemaName": ch["schemaName"],
                            "schemaEncoding": ch.get("schemaEncoding"),
                        }
                        if a.all or a.stall is not None or ch["topic"] == wanted:
                            if ch["encoding"] == "protobuf":
                                ch["class"] = protobuf_class(ch)
                            subscribe(ch)
                            if subscribed_at is None:
                                subscribed_at = time.monotonic()
                continue
            if raw[0] != MESSAGE_DATA:
                continue
            sid, stamp = struct.unpack_from("<IQ", raw, 1)
            payload = raw[13:]
            ch = subscriptions[sid]
            out["received"][ch["topic"]] = out["received"].get(ch["topic"], 0) + 1
            if ch["topic"] == "/estimate/fsvd":
                # CDR: a 4-byte header, then t_valid_ns, t_pub_ns, seq.
                seqs.append(struct.unpack_from("<Q", payload, 4 + 16)[0])
            if ch["schemaName"] == "foxglove.LocationFix" and ch["topic"] == wanted:
                fix = ch["class"].FromString(payload)
                t = fix.timestamp.seconds * 1_000_000_000 + fix.timestamp.nanos
                out["fixes"].append([t, fix.latitude, fix.longitude, fix.altitude])
    except ConnectionClosed:
        pass
    if seqs:
        out["estimate_seq_missing"] = (max(seqs) - min(seqs) + 1) - len(set(seqs))
    return out


if __name__ == "__main__":
    sys.exit(main())
