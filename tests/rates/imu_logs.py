"""Logs whose IMU runs at its own rate, written with the PyPI `mcap` writer alone (tests/rates.rs).

    imu_logs.py resample IN OUT PERIOD_MS JITTER SEED
        IN's messages but its IMU, the IMU read at intervals of PERIOD·(1 + u·JITTER) (u uniform
        in [−1, 1]) by linear interpolation between IN's IMU samples (take IN at 500 Hz);
        IN's estimates, innovations, health and clock dropped, its configuration kept but for
        `[sensors.imu] rate_hz`, which says 100 Hz: the log does not say its IMU's rate.
    imu_logs.py drive OUT PERIOD_MS JITTER SEED
        LOGS.md's straight drive north (a car), its IMU at PERIOD_MS jittered the same way.
"""
import math
import random
import re
import struct
import sys

from mcap.reader import make_reader
from mcap.writer import Writer

IMU_SCHEMA = ("uint64 t_valid_ns\nuint64 t_pub_ns\nuint64 seq\n"
              "float64[3] accel_b_mps2\nfloat64[3] gyro_b_radps\n")
IMU_FORMAT = "<3Q6d"
CDR_HEADER = b"\x00\x01\x00\x00"
DROPPED = ("/estimate/", "/innovation/", "/health/", "/clock")


def imu_times(end_ns, period_ns, jitter, seed):
    """The IMU's times of validity up to `end_ns`: 0, then each interval the period
    jittered by u·JITTER, u uniform in [−1, 1]."""
    rng = random.Random(seed)
    times = [0]
    while True:
        t = times[-1] + round(period_ns * (1.0 + rng.uniform(-1.0, 1.0) * jitter))
        if t > end_ns:
            return times
        times.append(t)


def imu_body(t_ns, seq, accel, gyro):
    return CDR_HEADER + struct.pack(IMU_FORMAT, t_ns, t_ns, seq, *accel, *gyro)


def resample(src, dst, period_ns, jitter, seed):
    with open(src, "rb") as f:
        reader = make_reader(f)
        metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        kept, imu, imu_schema = [], [], None
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if channel.topic == "/sensor/imu":
                imu_schema = schema
                t, _, _, *v = struct.unpack(IMU_FORMAT, message.data[4:])
                imu.append((t, v))
            elif not channel.topic.startswith(DROPPED):
                kept.append((message.log_time, message.publish_time, schema, channel.topic, message.data))
    out = []
    j = 0
    for seq, t in enumerate(imu_times(imu[-1][0], period_ns, jitter, seed)):
        while j + 1 < len(imu) and imu[j + 1][0] < t:
            j += 1
        (ta, va), (tb, vb) = imu[j], imu[min(j + 1, len(imu) - 1)]
        u = 0.0 if tb == ta else (t - ta) / (tb - ta)
        v = [a + (b - a) * u for a, b in zip(va, vb)]
        out.append((t, t, imu_schema, "/sensor/imu", imu_body(t, seq, v[:3], v[3:])))
    out += kept
    out.sort(key=lambda m: m[0])
    with open(dst, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="tests/rates/imu_logs.py")
        for name, record in metadata:
            if "config" in record:
                # The log says nothing true of its IMU's rate: the default's 100 Hz.
                record["config"] = re.sub(r"(\[sensors\.imu\][^\[]*?rate_hz = )[0-9.e+]+",
                                          r"\g<1>100.0", record["config"])
            w.add_metadata(name, record)
        schemas, channels = {}, {}
        for log_time, publish_time, schema, topic, data in out:
            if topic not in channels:
                if schema.name not in schemas:
                    schemas[schema.name] = w.register_schema(name=schema.name, encoding=schema.encoding,
                                                             data=schema.data)
                channels[topic] = w.register_channel(topic=topic, message_encoding="cdr",
                                                     schema_id=schemas[schema.name])
            w.add_message(channels[topic], log_time=log_time, publish_time=publish_time, data=data)
        w.finish()


DRIVE_SCHEMAS = {
    "fsvd_msgs/Imu": (IMU_SCHEMA, IMU_FORMAT),
    "fsvd_msgs/Gps": ("uint64 t_valid_ns\nuint64 t_pub_ns\nuint64 seq\nfloat64 lat_deg\n"
                      "float64 lon_deg\nfloat64 height_m\nfloat64[3] vel_n_mps\nfloat64 speed_mps\n"
                      "float64 course_deg\nfloat64 std_horizontal_m\nfloat64 std_vertical_m\n"
                      "float64 std_velocity_mps\nuint8 fix_type\nuint8 flags\nuint8 num_satellites\n",
                      "<3Q11d3B"),
    "fsvd_msgs/Odometer": ("uint64 t_valid_ns\nuint64 t_pub_ns\nuint64 seq\nfloat64 speed_mps\n"
                           "float64[4] wheel_speed_mps\n", "<3Q5d"),
    "fsvd_msgs/ReferenceState": ("uint64 t_valid_ns\nuint64 t_pub_ns\nuint64 seq\nfloat64[3] p_n_m\n"
                                 "float64[3] v_n_mps\nfloat64[4] q_nb\nfloat64[3] std_p_n_m\n"
                                 "uint32 frame\n", "<3Q13dI"),
}
DRIVE_TOPICS = {"/sensor/imu": "fsvd_msgs/Imu", "/sensor/gps": "fsvd_msgs/Gps",
                "/sensor/odometer": "fsvd_msgs/Odometer", "/reference/state": "fsvd_msgs/ReferenceState"}
LAT0, LON0, H0 = 49.8728, 8.6512, 160.0
DRIVE_CONFIG = f"""
[scenario]
name = "straight-north"
evaluation_window_s = [0.0, 30.0]
[scenario.origin]
lat_deg = {LAT0}
lon_deg = {LON0}
height_m = {H0}
[sensors.gps]
rate_hz = 10.0
horizontal_sigma_m = 0.5
[sensors.odometer]
rate_hz = 50.0
noise_mps = 0.1
"""


def drive(dst, period_ns, jitter, seed):
    """LOGS.md's worked example, a level car driving north at 12 m/s for 30 s, its IMU at
    its own times; the configuration leaves the IMU's rate at the default."""
    speed, g = 12.0, 9.81
    a, e2 = 6378137.0, 6.69437999014e-3
    r_north = a * (1 - e2) / (1 - e2 * math.sin(math.radians(LAT0)) ** 2) ** 1.5
    messages = []
    for seq, t in enumerate(imu_times(30_000_000_000 - 1, period_ns, jitter, seed)):
        messages.append((t, "/sensor/imu", (t, t, seq, 0.0, 0.0, -g, 0.0, 0.0, 0.0)))
    for k in range(3000):
        t = k * 10_000_000
        north = speed * t * 1e-9
        if k % 2 == 0:
            messages.append((t, "/sensor/odometer", (t, t, k // 2, speed, *[math.nan] * 4)))
        if k % 10 == 0:
            messages.append((t, "/sensor/gps", (t, t, k // 10, LAT0 + math.degrees(north / r_north), LON0, H0,
                                                speed, 0.0, math.nan, speed, 0.0, math.nan, math.nan,
                                                math.nan, 3, 2 | 4 | 1, 0)))
            messages.append((t, "/reference/state", (t, t, k // 10, north, 0.0, 0.0, speed, 0.0, 0.0, 1.0,
                                                     0.0, 0.0, 0.0, math.nan, math.nan, math.nan, 0)))
    messages.sort(key=lambda m: m[0])
    with open(dst, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="tests/rates/imu_logs.py")
        w.add_metadata("fsvd.run", {"contract_version": "2", "vehicle": "car", "config": DRIVE_CONFIG})
        channels = {}
        for topic, name in DRIVE_TOPICS.items():
            schema_id = w.register_schema(name=name, encoding="ros2msg", data=DRIVE_SCHEMAS[name][0].encode())
            channels[topic] = w.register_channel(topic=topic, message_encoding="cdr", schema_id=schema_id)
        for t, topic, fields in messages:
            body = CDR_HEADER + struct.pack(DRIVE_SCHEMAS[DRIVE_TOPICS[topic]][1], *fields)
            w.add_message(channels[topic], log_time=t, publish_time=t, data=body)
        w.finish()


if __name__ == "__main__":
    mode = sys.argv[1]
    if mode == "resample":
        resample(sys.argv[2], sys.argv[3], round(float(sys.argv[4]) * 1e6), float(sys.argv[5]), int(sys.argv[6]))
    elif mode == "drive":
        drive(sys.argv[2], round(float(sys.argv[3]) * 1e6), float(sys.argv[4]), int(sys.argv[5]))
    else:
        sys.exit(f"unknown mode {mode}: resample or drive")
