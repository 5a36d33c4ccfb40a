"""A flight controller in Python that is not fsvd's: it flies the simulated quadrotor of
`fsvd launch --clock wall --external-controller` through a take-off and a hover, closing its
loops on an estimate it names (default /estimate/ins), over the bus contract (CONTRACT.md).

It is built on two things only: the generated contract module and the PyPI `iceoryx2`
package (0.10, as fsvd's). Generate the module, start a run, then this:

    fsvd contract --python > fsvd_contract.py
    fsvd launch --clock wall --external-controller --duration 30 --prefix myrun &
    python3 examples/python_flight_controller.py --prefix myrun --duration 30

For each estimate valid at t_k it sends the motor voltages for [t_k + 10 ms, t_k + 20 ms):
on the ground idle voltages with `landed` set; then a minimum-jerk climb to --height m above
the take-off point, and a hover there. The control law is fsvd's own cascade (position ->
thrust vector -> attitude -> body rates -> moments, inverse mixer, inverse propulsion model),
with the vehicle's parameters read from the vehicle file, the same keys fsvd reads.
"""

import argparse
import ctypes
import math
import sys
import time
import tomllib

import iceoryx2 as iox2

import fsvd_contract as contract

TICK_NS = 10_000_000

# The gains of config/controller.toml (fsvd's own controller, tuned on this vehicle).
KP = (1.5, 1.5, 2.0)
KD = (2.4, 2.4, 2.8)
KI = (0.2, 0.2, 0.3)
INTEGRAL_LIMIT_MPS2 = 1.5
KP_ATTITUDE = (7.0, 7.0, 3.0)
KP_RATE = (22.0, 22.0, 8.0)
MAX_TILT_RAD = math.radians(30.0)
# Below this height over the take-off point the climb is level, with no horizontal feedback:
# an estimate's error must not drag a vehicle still on its feet across the ground.
CLEARANCE_M = 0.3


class Vehicle:
    """The quadrotor's parameters, by the vehicle file's keys (CONTRACT.md, "The vehicle")."""

    def __init__(self, path):
        with open(path, "rb") as f:
            v = tomllib.load(f)
        self.r_a = v["armature_resistance_ohm"]
        self.psi = v["motor_flux_vs"]
        self.k_t = v["torque_per_thrust_m"]
        self.k_m = v.get("bearing_friction_nms", 0.0)
        self.mass = v["mass_kg"]
        self.arm = v["arm_m"]
        self.inertia = (v["inertia_xy_kgm2"], v["inertia_xy_kgm2"], v["inertia_z_kgm2"])
        self.rot_drag = (v["rot_drag_xy"], v["rot_drag_xy"], v["rot_drag_z"])
        self.drag = (v["drag_xy"], v["drag_xy"], v["drag_z"])
        self.ct0, self.ct1, self.ct2 = v["thrust_ct0"], v["thrust_ct1"], v["thrust_ct2"]
        self.battery_v = v["battery_v"]

    def speed_for_thrust(self, thrust, v1):
        """Rotor speed giving `thrust` at inflow v1: F = C_T0 w^2 + C_T1 v1 w - C_T2 |v1| v1."""
        rhs = max(thrust, 0.0) + self.ct2 * abs(v1) * v1
        b = self.ct1 * v1
        disc = max(b * b + 4.0 * self.ct0 * max(rhs, 0.0), 0.0)
        return max((-b + math.sqrt(disc)) / (2.0 * self.ct0), 0.0)

    def voltage_for(self, omega, thrust):
        """Steady-state motor: U = R_A (k_T F + k_m w) / Psi + Psi w."""
        current = (self.k_t * thrust + self.k_m * omega) / self.psi
        return self.r_a * current + self.psi * omega

    def max_thrust(self):
        """One rotor's thrust at the battery voltage, hovering (inflow 0)."""
        a = self.k_t * self.ct0
        b = self.k_m + self.psi**2 / self.r_a
        c = -self.psi * self.battery_v / self.r_a
        omega = (-b + math.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)
        return self.ct0 * omega * omega


# Rotor positions in the body frame (FRD), "+" layout: 0 front, 1 right, 2 rear, 3 left.
def rotor_position(arm, i):
    return ((arm, 0.0, 0.0), (0.0, arm, 0.0), (-arm, 0.0, 0.0), (0.0, -arm, 0.0))[i]


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def norm(a):
    return math.sqrt(dot(a, a))


def dcm_nb(q):
    """Body -> NED rotation matrix (rows) of the Hamilton quaternion [w, x, y, z]."""
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def mat_vec(m, v):
    return tuple(dot(row, v) for row in m)


def mat_t_vec(m, v):
    return tuple(m[0][i] * v[0] + m[1][i] * v[1] + m[2][i] * v[2] for i in range(3))


def quat_from_dcm(m):
    """Hamilton [w, x, y, z] of a rotation matrix (Shepperd's method)."""
    tr = m[0][0] + m[1][1] + m[2][2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        return (0.25 * s, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s)
    if m[0][0] > m[1][1] and m[0][0] > m[2][2]:
        s = 2.0 * math.sqrt(1.0 + m[0][0] - m[1][1] - m[2][2])
        return ((m[2][1] - m[1][2]) / s, 0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s)
    if m[1][1] > m[2][2]:
        s = 2.0 * math.sqrt(1.0 + m[1][1] - m[0][0] - m[2][2])
        return ((m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s)
    s = 2.0 * math.sqrt(1.0 + m[2][2] - m[0][0] - m[1][1])
    return ((m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s)


def quat_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def log_map(q):
    """Rotation vector of a unit quaternion, the short way round."""
    w, x, y, z = q
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2 * x, 2 * y, 2 * z)
    angle = 2.0 * math.atan2(s, w)
    return (x / s * angle, y / s * angle, z / s * angle)


def min_jerk(tau):
    """Position, velocity and acceleration shape (per unit time) of a minimum-jerk move."""
    tau = min(max(tau, 0.0), 1.0)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    ds = 30 * tau**2 - 60 * tau**3 + 30 * tau**4
    dds = 60 * tau - 180 * tau**2 + 120 * tau**3
    return s, ds, dds


class Controller:
    def __init__(self, vehicle, gravity, idle_v, takeoff_s, climb_s, height_m):
        self.v = vehicle
        self.g = gravity
        self.idle_v = idle_v
        self.takeoff_ns = int(takeoff_s * 1e9)
        self.climb_s = climb_s
        self.height = height_m
        self.landed = True
        self.origin = None  # (north, east, down, yaw) where the take-off began
        self.integral = [0.0, 0.0, 0.0]
        self.clear = False

    def command(self, t_valid_ns, voltages):
        return contract.MotorCommand(
            t_valid_ns=t_valid_ns,
            voltage_v=(ctypes.c_double * 4)(*voltages),
            pwm=(ctypes.c_double * 4)(*[math.nan] * 4),
            battery_v=self.v.battery_v,
            landed=1 if self.landed else 0,
            armed=1,
            mode=contract.COMMAND_MODE_VOLTAGE,
        )

    def step(self, e):
        """The command for the tick after the estimate `e`'s."""
        t_next = e.t_valid_ns + TICK_NS
        usable = e.status in (contract.STATUS_VALID, contract.STATUS_DEGRADED)
        if not usable or e.t_valid_ns < self.takeoff_ns:
            # On the ground until the estimate is usable and the take-off time has come.
            if not usable and not self.landed:
                print(f"estimate status {e.status} at t = {e.t_valid_ns * 1e-9:.2f} s in flight: holding idle", file=sys.stderr)
            return self.command(t_next, [self.idle_v] * 4)
        p, vel, q, w = tuple(e.p_n_m), tuple(e.v_n_mps), tuple(e.q_nb), tuple(e.omega_b_radps)
        if not all(math.isfinite(c) for c in w):
            w = (0.0, 0.0, 0.0)
        c_nb = dcm_nb(q)
        if self.origin is None:
            yaw = math.atan2(c_nb[1][0], c_nb[0][0])
            self.origin = (p[0], p[1], p[2], yaw)
        north, east, down0, yaw = self.origin
        s, ds, dds = min_jerk((e.t_valid_ns - self.takeoff_ns) * 1e-9 / self.climb_s)
        ref_p = (north, east, down0 - self.height * s)
        ref_v = (0.0, 0.0, -self.height * ds / self.climb_s)
        ref_a = (0.0, 0.0, -self.height * dds / self.climb_s**2)
        e_p = [ref_p[i] - p[i] for i in range(3)]
        e_v = [ref_v[i] - vel[i] for i in range(3)]
        a_ref = list(ref_a)
        self.clear = self.clear or p[2] < down0 - CLEARANCE_M
        dt = TICK_NS * 1e-9
        if self.clear:
            for i in range(3):
                self.integral[i] += e_p[i] * dt
        else:
            e_p[0] = e_p[1] = e_v[0] = e_v[1] = a_ref[0] = a_ref[1] = 0.0
        integral = [max(-INTEGRAL_LIMIT_MPS2, min(INTEGRAL_LIMIT_MPS2, KI[i] * self.integral[i])) for i in range(3)]
        self.integral = [integral[i] / KI[i] for i in range(3)]
        a_cmd = [a_ref[i] + KP[i] * e_p[i] + KD[i] * e_v[i] + integral[i] for i in range(3)]
        # Thrust vector: m (a - g) less the air's drag at the current velocity.
        v_b = mat_t_vec(c_nb, vel)
        drag_n = mat_vec(c_nb, tuple(-self.v.drag[i] * v_b[i] * abs(v_b[i]) for i in range(3)))
        f = [(a_cmd[i] - (self.g if i == 2 else 0.0)) * self.v.mass - drag_n[i] for i in range(3)]
        up = max(-f[2], 0.1 * self.v.mass * self.g)
        h = math.hypot(f[0], f[1])
        max_h = up * math.tan(MAX_TILT_RAD)
        if h > max_h:
            f[0], f[1] = f[0] * max_h / h, f[1] * max_h / h
        f[2] = -up
        # Desired attitude: body z against the thrust, body x towards the take-off heading.
        n = norm(f)
        b3 = (-f[0] / n, -f[1] / n, -f[2] / n)
        b2 = cross(b3, (math.cos(yaw), math.sin(yaw), 0.0))
        b2 = tuple(c / norm(b2) for c in b2)
        b1 = cross(b2, b3)
        q_des = quat_from_dcm(tuple((b1[r], b2[r], b3[r]) for r in range(3)))
        e_att = log_map(quat_mul((q[0], -q[1], -q[2], -q[3]), q_des))
        omega_des = [KP_ATTITUDE[i] * e_att[i] for i in range(3)]
        j = self.v.inertia
        alpha = [KP_RATE[i] * (omega_des[i] - w[i]) for i in range(3)]
        jw = (j[0] * w[0], j[1] * w[1], j[2] * w[2])
        gyro = cross(w, jw)
        moment = [j[i] * alpha[i] + gyro[i] + self.v.rot_drag[i] * w[i] * abs(w[i]) for i in range(3)]
        total = max(dot(f, mat_vec(c_nb, (0.0, 0.0, -1.0))), 0.0)
        if self.landed and total >= self.v.mass * self.g:
            self.landed = False
        # Inverse mixer: roll l (F3 - F1), pitch l (F0 - F2), yaw k_T (-F0 + F1 - F2 + F3).
        l, kt, base = self.v.arm, self.v.k_t, total / 4.0
        thrust = (
            base + moment[1] / (2 * l) - moment[2] / (4 * kt),
            base - moment[0] / (2 * l) + moment[2] / (4 * kt),
            base - moment[1] / (2 * l) - moment[2] / (4 * kt),
            base + moment[0] / (2 * l) + moment[2] / (4 * kt),
        )
        limit = self.v.max_thrust()
        voltages = []
        for i in range(4):
            thrust_i = min(max(thrust[i], 0.0), limit)
            r = rotor_position(l, i)
            wr = cross(w, r)
            v1 = -(v_b[2] + wr[2])
            omega = self.v.speed_for_thrust(thrust_i, v1)
            voltages.append(min(max(self.v.voltage_for(omega, thrust_i), 0.0), self.v.battery_v))
        return self.command(t_next, voltages)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prefix", required=True, help="the run's service prefix (fsvd launch --prefix)")
    ap.add_argument("--estimate", default=contract.TOPIC_ESTIMATE_PREFIX + "ins", help="the estimate topic to fly on")
    ap.add_argument("--duration", type=float, required=True, help="run seconds to fly (the run's --duration)")
    ap.add_argument("--vehicle", default="config/vehicles/quadrotor.toml", help="vehicle file (fsvd's keys)")
    ap.add_argument("--gravity", type=float, default=9.8101, help="m/s^2 at the run's origin")
    ap.add_argument("--idle-v", type=float, default=3.0, help="idle voltage on the ground, V")
    ap.add_argument("--takeoff-s", type=float, default=3.0, help="run time of the take-off, s")
    ap.add_argument("--climb-s", type=float, default=6.0, help="duration of the climb, s")
    ap.add_argument("--height", type=float, default=5.0, help="hover height over the take-off point, m")
    args = ap.parse_args()

    controller = Controller(Vehicle(args.vehicle), args.gravity, args.idle_v, args.takeoff_s, args.climb_s, args.height)
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    estimate_name = args.prefix + args.estimate
    command_name = args.prefix + contract.TOPIC_MOTOR_COMMAND
    estimates = contract.open_publish_subscribe(node, estimate_name, contract.Estimate).subscriber_builder().buffer_size(
        contract.SERVICE_SUBSCRIBER_MAX_BUFFER_SIZE
    ).create()
    wake = contract.open_event(node, estimate_name).listener_builder().create()
    commands = contract.open_publish_subscribe(node, command_name, contract.MotorCommand).publisher_builder().create()
    notify = contract.open_event(node, command_name).notifier_builder().create()

    end_ns = int(args.duration * 1e9)
    seq, last_t, sent = 0, None, 0
    started = time.monotonic()
    last_heard = started
    while True:
        wake.timed_wait(iox2.Duration.from_millis(100))
        latest = None
        while True:
            sample = estimates.receive()
            if sample is None:
                break
            latest = contract.Estimate.from_buffer_copy(sample.payload().contents)
        now = time.monotonic()
        if latest is None:
            # Before the run starts the estimator is silent; after its end, for good.
            limit = 60.0 if last_t is None else 3.0
            if now - (started if last_t is None else last_heard) > limit:
                if last_t is None:
                    print(f"no estimate on {estimate_name} within {limit:.0f} s", file=sys.stderr)
                    return 1
                break
            continue
        last_heard = now
        if last_t is not None and latest.t_valid_ns <= last_t:
            continue
        last_t = latest.t_valid_ns
        command = controller.step(latest)
        command.seq = seq
        command.t_pub_ns = latest.t_pub_ns
        commands.send_copy(command)
        notify.notify()
        seq += 1
        sent += 1
        if last_t >= end_ns:
            break
    print(f"sent {sent} commands, flew on {estimate_name} to t = {last_t * 1e-9:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
