"""A Zenoh peer of `fsvd bridge --zenoh`, on the PyPI `eclipse-zenoh` package and the module
`fsvd contract --python` generates (on PYTHONPATH).

  listen   listens on an endpoint, takes every Estimate put on KEY and prints them as JSON:
           t_valid_ns, seq, t_pub_ns, p_n_m and the CLOCK_MONOTONIC arrival of each; with
           --iceoryx2-prefix it also takes the same topic straight off the run's bus, so that
           each sample's bridge latency (Zenoh arrival − bus arrival) is measured on one clock.
  command  listens on an endpoint, follows the run's /clock over Zenoh and puts a ground-idle
           MotorCommand (3 V, landed) for t_k + 10 ms on each tick, as
           examples/outside_flight_controller.rs does over iceoryx2.

The payload on every key is the topic's CDR exactly as an MCAP log records it: the 4-byte
encapsulation header (00 01 00 00), then the struct's bytes up to its last field (no tail
padding; CONTRACT.md, "Types").
"""

import argparse
import ctypes
import json
import sys
import threading
import time

import zenoh

import fsvd_contract as contract

CDR_LE = b"\x00\x01\x00\x00"


def cdr_size(message_type):
    """The CDR body's length: the struct's bytes up to its last field, without tail padding."""
    return max(getattr(message_type, name).offset + getattr(message_type, name).size for name, _ in message_type._fields_)


def decode(payload, message_type):
    body = bytes(payload)
    if body[:4] != CDR_LE or len(body) != 4 + cdr_size(message_type):
        raise ValueError(f"{len(body)} bytes are not a CDR {message_type.type_name()}")
    return message_type.from_buffer_copy(body[4:].ljust(ctypes.sizeof(message_type), b"\0"))


def encode(message):
    return CDR_LE + bytes(message)[: cdr_size(type(message))]


def session(endpoint):
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    return zenoh.open(config)


def bus_arrivals(prefix, topic, arrivals, stop):
    """Arrival time (CLOCK_MONOTONIC ns) of each sample of `topic` on the run's bus, by seq."""
    import iceoryx2 as iox2

    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    name = prefix + topic
    sub = (
        contract.open_publish_subscribe(node, name, contract.Estimate)
        .subscriber_builder()
        .buffer_size(contract.SERVICE_SUBSCRIBER_MAX_BUFFER_SIZE)
        .create()
    )
    wake = contract.open_event(node, name).listener_builder().create()
    while not stop.is_set():
        wake.timed_wait(iox2.Duration.from_millis(100))
        while True:
            sample = sub.receive()
            if sample is None:
                break
            now = time.monotonic_ns()
            e = contract.Estimate.from_buffer_copy(sample.payload().contents)
            arrivals.setdefault(e.seq, now)


def listen(args):
    received, lock, malformed = [], threading.Lock(), []

    def on_sample(sample):
        now = time.monotonic_ns()
        try:
            e = decode(sample.payload.to_bytes(), contract.Estimate)
        except ValueError as err:
            malformed.append(str(err))
            return
        with lock:
            received.append(
                {
                    "t_valid_ns": e.t_valid_ns,
                    "t_pub_ns": e.t_pub_ns,
                    "seq": e.seq,
                    "p_n_m": list(e.p_n_m),
                    "arrival_ns": now,
                }
            )

    bus, stop, bus_thread = {}, threading.Event(), None
    with session(args.endpoint) as s:
        sub = s.declare_subscriber(args.key, on_sample)
        if args.iceoryx2_prefix:
            topic = args.key[args.key.index("/estimate/") :]
            bus_thread = threading.Thread(target=bus_arrivals, args=(args.iceoryx2_prefix, topic, bus, stop), daemon=True)
            bus_thread.start()
        print("listening", flush=True)
        started = time.monotonic()
        while True:
            time.sleep(0.1)
            with lock:
                n, last = len(received), received[-1]["arrival_ns"] if received else None
            idle = (time.monotonic_ns() - last) * 1e-9 if last else time.monotonic() - started
            if (n and idle > args.idle) or (not n and idle > args.wait):
                break
        sub.undeclare()
        stop.set()
    report = {"received": received, "malformed": malformed}
    if bus_thread:
        bus_thread.join(timeout=1)
        lat = sorted(r["arrival_ns"] - bus[r["seq"]] for r in received if r["seq"] in bus)
        if lat:
            report["latency_us"] = {
                "n": len(lat),
                "median": lat[len(lat) // 2] / 1e3,
                "p99": lat[min(len(lat) - 1, int(0.99 * len(lat)))] / 1e3,
                "max": lat[-1] / 1e3,
            }
    json.dump(report, sys.stdout)
    return 0


def command(args):
    ticks, lock = [], threading.Condition()

    def on_clock(sample):
        try:
            c = decode(sample.payload.to_bytes(), contract.Clock)
        except ValueError:
            return
        with lock:
            ticks.append(c.t_valid_ns)
            lock.notify()

    end_ns = int(args.duration * 1e9)
    sent, last_t = 0, None
    with session(args.endpoint) as s:
        s.declare_subscriber(args.prefix + contract.TOPIC_CLOCK, on_clock)
        pub = s.declare_publisher(args.prefix + contract.TOPIC_MOTOR_COMMAND)
        print("listening", flush=True)
        started = time.monotonic()
        while last_t is None or last_t < end_ns:
            with lock:
                lock.wait(timeout=0.1)
                t = ticks[-1] if ticks else None
            if t is None or t == last_t:
                silent = time.monotonic() - started
                if last_t is None and silent > args.wait:
                    print(f"no /clock within {args.wait:.0f} s", file=sys.stderr)
                    return 1
                continue
            last_t = t
            if args.garbage and sent == 0:
                # A peer's garbage on the command key first: the bridge must say so and go on.
                pub.put(b"not a command")
            c = contract.MotorCommand()
            c.t_valid_ns = t + 10_000_000
            c.seq = sent
            c.voltage_v[:] = [3.0] * 4
            c.pwm[:] = [float("nan")] * 4
            c.battery_v = float("nan")
            c.landed = 1
            pub.put(encode(c))
            sent += 1
    print(f"sent {sent} commands to t = {last_t * 1e-9:.2f} s", file=sys.stderr)
    return 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="mode", required=True)
    lp = sub.add_parser("listen")
    lp.add_argument("--endpoint", required=True, help="where to listen, e.g. tcp/127.0.0.1:7447")
    lp.add_argument("--key", default="fsvd/estimate/fsvd", help="the key of the estimates")
    lp.add_argument("--iceoryx2-prefix", help="the run's bus prefix, to time each sample's bridge latency")
    lp.add_argument("--idle", type=float, default=3.0, help="seconds without a sample that end the listening")
    lp.add_argument("--wait", type=float, default=120.0, help="seconds to wait for the first sample")
    cp = sub.add_parser("command")
    cp.add_argument("--endpoint", required=True)
    cp.add_argument("--prefix", default="fsvd", help="the bridge's --zenoh-prefix")
    cp.add_argument("--duration", type=float, required=True, help="run seconds to command")
    cp.add_argument("--wait", type=float, default=60.0, help="seconds to wait for the first /clock")
    cp.add_argument("--garbage", action="store_true", help="put one malformed sample on the command key before the first command")
    args = ap.parse_args()
    return listen(args) if args.mode == "listen" else command(args)


if __name__ == "__main__":
    sys.exit(main())
