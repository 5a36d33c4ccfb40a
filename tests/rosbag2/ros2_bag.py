"""Writes ROS 2 bags (MCAP, CDR) of the standard message types with the PyPI
`mcap-ros2-support` writer, for the tests of `fsvd import rosbag2`.

`python3 ros2_bag.py comma2k19 DRIVE_DIR OUT.mcap [--no-gnss-velocity] [--no-wheel-speed]`
writes the comma2k19 drive as a ROS 2 system would record it: the IMU (`/imu/data`,
sensor_msgs/Imu, FLU), the u-blox fix (`/gnss/fix`, NavSatFix, its σ in the covariance) and
velocity (`/gnss/vel`, TwistStamped, ENU; no vertical speed in the data: NaN), the CAN speed
(`/vehicle/speed`, TwistStamped, forward), the magnetometer (`/imu/mag`, MagneticField, T)
and comma's reference (`/reference/odom`, Odometry: pose ENU about the first reference fix,
twist in the body, FLU). It prints the datum as LAT,LON,H for `--datum`.
"""

import math
import struct
import sys
from pathlib import Path

from mcap_ros2.writer import Writer

SEP = "=" * 80 + "\n"
HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
TIME = "int32 sec\nuint32 nanosec\n"
VECTOR3 = "float64 x\nfloat64 y\nfloat64 z\n"
QUATERNION = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
TWIST = "Vector3 linear\nVector3 angular\n"
POSE = "Point position\nQuaternion orientation\n"
POINT = "float64 x\nfloat64 y\nfloat64 z\n"


def msgdef(main, *deps):
    """A message definition with its dependencies, as ROS 2 bags store it."""
    return main + "".join(f"{SEP}MSG: {name}\n{text}" for name, text in deps)


H = [("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME)]
V3 = ("geometry_msgs/Vector3", VECTOR3)
Q = ("geometry_msgs/Quaternion", QUATERNION)
TW = ("geometry_msgs/Twist", TWIST)
DEFS = {
    "sensor_msgs/msg/Imu": msgdef(
        "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\n"
        "geometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\n"
        "geometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n",
        *H, Q, V3),
    "sensor_msgs/msg/NavSatFix": msgdef(
        "std_msgs/Header header\nsensor_msgs/NavSatStatus status\nfloat64 latitude\nfloat64 longitude\n"
        "float64 altitude\nfloat64[9] position_covariance\nuint8 position_covariance_type\n",
        *H, ("sensor_msgs/NavSatStatus", "int8 status\nuint16 service\n")),
    "geometry_msgs/msg/TwistStamped": msgdef(
        "std_msgs/Header header\ngeometry_msgs/Twist twist\n", *H, TW, V3),
    "geometry_msgs/msg/TwistWithCovarianceStamped": msgdef(
        "std_msgs/Header header\ngeometry_msgs/TwistWithCovariance twist\n", *H,
        ("geometry_msgs/TwistWithCovariance", "geometry_msgs/Twist twist\nfloat64[36] covariance\n"), TW, V3),
    "sensor_msgs/msg/MagneticField": msgdef(
        "std_msgs/Header header\ngeometry_msgs/Vector3 magnetic_field\nfloat64[9] magnetic_field_covariance\n",
        *H, V3),
    "sensor_msgs/msg/FluidPressure": msgdef(
        "std_msgs/Header header\nfloat64 fluid_pressure\nfloat64 variance\n", *H),
    "geometry_msgs/msg/PoseStamped": msgdef(
        "std_msgs/Header header\ngeometry_msgs/Pose pose\n", *H,
        ("geometry_msgs/Pose", POSE), ("geometry_msgs/Point", POINT), Q),
    "nav_msgs/msg/Odometry": msgdef(
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist\n", *H,
        ("geometry_msgs/PoseWithCovariance", "geometry_msgs/Pose pose\nfloat64[36] covariance\n"),
        ("geometry_msgs/Pose", POSE), ("geometry_msgs/Point", POINT), Q,
        ("geometry_msgs/TwistWithCovariance", "geometry_msgs/Twist twist\nfloat64[36] covariance\n"), TW, V3),
}

# The drive's boot clock put on a plausible epoch (2018-08-02), so that the stamps are as
# large as a real bag's.
EPOCH_NS = 1_533_198_887 * 10**9


def read_npy(path):
    """A NumPy .npy file of little-endian float64 as (shape, rows), without NumPy."""
    data = Path(path).read_bytes()
    assert data[:6] == b"\x93NUMPY", path
    major = data[6]
    (hlen,), start = (struct.unpack("<H", data[8:10]), 10) if major == 1 else (struct.unpack("<I", data[8:12]), 12)
    header = eval(data[start:start + hlen].decode("latin1"), {"__builtins__": {}}, {"True": True, "False": False})
    assert header["descr"] == "<f8", path
    shape = header["shape"]
    values = struct.unpack(f"<{len(data[start + hlen:]) // 8}d", data[start + hlen:])
    rows, cols = shape[0], (shape[1] if len(shape) > 1 else 1)
    if header["fortran_order"] and cols > 1:
        return [[values[c * rows + r] for c in range(cols)] for r in range(rows)]
    return [list(values[r * cols:(r + 1) * cols]) for r in range(rows)]


A, F = 6378137.0, 1 / 298.257223563
E2 = F * (2 - F)


def ecef_to_geodetic(x, y, z):
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    lat = math.atan2(z, p * (1 - E2))
    for _ in range(10):
        n = A / math.sqrt(1 - E2 * math.sin(lat) ** 2)
        h = p / math.cos(lat) - n
        lat = math.atan2(z, p * (1 - E2 * n / (n + h)))
    n = A / math.sqrt(1 - E2 * math.sin(lat) ** 2)
    return lat, lon, p / math.cos(lat) - n


def enu_from_ecef(lat, lon):
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    return [[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]]


def mat_vec(m, v):
    return [sum(m[i][k] * v[k] for k in range(3)) for i in range(3)]


def mat_mul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def quat_to_mat(w, x, y, z):
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def mat_to_quat(m):
    """(w, x, y, z) of a rotation matrix (Shepperd's method)."""
    t = m[0][0] + m[1][1] + m[2][2]
    if t > 0:
        s = 2 * math.sqrt(1 + t)
        return s / 4, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s
    i = max(range(3), key=lambda k: m[k][k])
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2 * math.sqrt(1 + m[i][i] - m[j][j] - m[k][k])
    q = [0.0] * 4
    q[0] = (m[k][j] - m[j][k]) / s
    q[1 + i] = s / 4
    q[1 + j] = (m[j][i] + m[i][j]) / s
    q[1 + k] = (m[k][i] + m[i][k]) / s
    return tuple(q)


FRD_TO_FLU = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]


def flu(v):
    return [v[0], -v[1], -v[2]]


def header(t_s, frame):
    ns = EPOCH_NS + round(t_s * 1e9)
    return {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": frame}


class Bag:
    def __init__(self, path):
        self.file = open(path, "wb")
        self.writer = Writer(self.file)
        self.schemas = {}
        self.written = []

    def write(self, topic, datatype, message, t_s):
        if datatype not in self.schemas:
            self.schemas[datatype] = self.writer.register_msgdef(datatype, DEFS[datatype])
        self.written.append((EPOCH_NS + round(t_s * 1e9), topic, datatype, message))

    def finish(self):
        # In log-time order, as a recorder writes.
        for ns, topic, datatype, message in sorted(self.written, key=lambda w: w[0]):
            self.writer.write_message(topic, self.schemas[datatype], message, log_time=ns, publish_time=ns)
        self.writer.finish()
        self.file.close()


def comma2k19(drive, out, gnss_velocity=True, wheel_speed=True):
    d = Path(drive)
    stream = lambda rel: (read_npy(d / rel / "t"), read_npy(d / rel / "value"))
    (t_imu, acc), (_, gyro) = stream("processed_log/IMU/accelerometer"), stream("processed_log/IMU/gyro")
    t_mag, mag = stream("processed_log/IMU/magnetometer")
    t_gnss, gnss = stream("processed_log/GNSS/live_gnss_ublox")
    t_can, can = stream("processed_log/CAN/speed")
    t_ref = read_npy(d / "global_pose/frame_times")
    pos, vel = read_npy(d / "global_pose/frame_positions"), read_npy(d / "global_pose/frame_velocities")
    ori = read_npy(d / "global_pose/frame_orientations")

    lat0, lon0, h0 = ecef_to_geodetic(*pos[0])
    r_enu = enu_from_ecef(lat0, lon0)
    bag = Bag(out)
    for (t,), a, w in zip(t_imu, acc, gyro):
        bag.write("/imu/data", "sensor_msgs/msg/Imu", {
            "header": header(t, "base_link"),
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            "orientation_covariance": [-1.0] + [0.0] * 8,
            "angular_velocity": dict(zip("xyz", flu(w))),
            "angular_velocity_covariance": [0.015**2, 0, 0, 0, 0.015**2, 0, 0, 0, 0.015**2],
            "linear_acceleration": dict(zip("xyz", flu(a))),
            "linear_acceleration_covariance": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
        }, t)
    for (t,), m in zip(t_mag, mag):
        bag.write("/imu/mag", "sensor_msgs/msg/MagneticField", {
            "header": header(t, "base_link"),
            "magnetic_field": dict(zip("xyz", [c * 1e-6 for c in flu(m)])),
            "magnetic_field_covariance": [0.0] * 9,
        }, t)
    for (t,), (lat, lon, speed, _utc, alt, bearing) in zip(t_gnss, gnss):
        bag.write("/gnss/fix", "sensor_msgs/msg/NavSatFix", {
            "header": header(t, "gnss"),
            "status": {"status": 0, "service": 1},
            "latitude": lat, "longitude": lon, "altitude": alt,
            # The u-blox log has no accuracy: the σ the direct import's sensor priors take.
            "position_covariance": [0.25, 0, 0, 0, 0.25, 0, 0, 0, 1.0],
            "position_covariance_type": 2,
        }, t)
        if gnss_velocity:
            c = math.radians(bearing)
            bag.write("/gnss/vel", "geometry_msgs/msg/TwistStamped", {
                "header": header(t, "gnss"),
                "twist": {"linear": {"x": speed * math.sin(c), "y": speed * math.cos(c), "z": float("nan")},
                          "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
            }, t)
    if wheel_speed:
        for (t,), (s,) in zip(t_can, can):
            bag.write("/vehicle/speed", "geometry_msgs/msg/TwistStamped", {
                "header": header(t, "base_link"),
                "twist": {"linear": {"x": s, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
            }, t)
    p0 = pos[0]
    for (t,), p, v, o in zip(t_ref, pos, vel, ori):
        p_enu = mat_vec(r_enu, [p[i] - p0[i] for i in range(3)])
        c_enu_flu = mat_mul(mat_mul(r_enu, quat_to_mat(*o)), FRD_TO_FLU)
        w, x, y, z = mat_to_quat(c_enu_flu)
        v_enu = mat_vec(r_enu, v)
        v_flu = [sum(c_enu_flu[k][i] * v_enu[k] for k in range(3)) for i in range(3)]
        bag.write("/reference/odom", "nav_msgs/msg/Odometry", {
            "header": header(t, "map"),
            "child_frame_id": "base_link",
            "pose": {"pose": {"position": dict(zip("xyz", p_enu)), "orientation": {"x": x, "y": y, "z": z, "w": w}},
                     "covariance": [0.0] * 36},
            "twist": {"twist": {"linear": dict(zip("xyz", v_flu)), "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
                      "covariance": [0.0] * 36},
        }, t)
    bag.finish()
    print(f"{math.degrees(lat0)!r},{math.degrees(lon0)!r},{h0!r}")


if __name__ == "__main__":
    args = sys.argv[1:]
    if len(args) >= 3 and args[0] == "comma2k19":
        comma2k19(args[1], args[2], "--no-gnss-velocity" not in args, "--no-wheel-speed" not in args)
    else:
        sys.exit(__doc__)
