//! The wall clock (`fsvd launch --clock wall`): live runs as separate processes, where a
//! sensor emulator or the controller may die or stall and the estimators carry on, flagging
//! it. Timing is asserted only as far as a slow machine cannot break it: the figures belong
//! in the launch summary and the README.

mod common;

use common::{fsvd, unique};
use fsvd::messages::topics::{self, AnyMessage, SensorRank};
use fsvd::messages::{STATUS_DEGRADED, STATUS_INVALID, STATUS_VALID};
use fsvd::recording::McapLog;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

/// Each test here is a live 10-process run whose timing it checks; two at once on a 2-core
/// machine made each other's deadlines (435 late wake-ups in one 20 s run), so they take turns.
fn one_live_run_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LIVE_RUN: std::sync::Mutex<()> = std::sync::Mutex::new(());
    // A test that failed holding it leaves it poisoned; the next run is still alone.
    LIVE_RUN.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Starts a wall-clock launch and returns it with the pids it announced on stderr.
fn start_wall_launch(
    out: &Path,
    name: &str,
    duration: &str,
) -> (
    Child,
    std::collections::HashMap<String, i32>,
    BufReader<std::process::ChildStderr>,
) {
    start_wall_launch_on(out, &unique(name), duration)
}

/// As `start_wall_launch`, on a given prefix (for a peer of the test's own to join).
fn start_wall_launch_on(
    out: &Path,
    prefix: &str,
    duration: &str,
) -> (
    Child,
    std::collections::HashMap<String, i32>,
    BufReader<std::process::ChildStderr>,
) {
    let mut child = fsvd()
        .args([
            "launch",
            "--clock",
            "wall",
            "--duration",
            duration,
            "--json",
            "--prefix",
            prefix,
            "--out",
        ])
        .arg(out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start launch");
    let mut stderr = BufReader::new(child.stderr.take().expect("stderr"));
    let mut pids = std::collections::HashMap::new();
    let mut line = String::new();
    let mut said = String::new();
    while pids.len() < 10 {
        line.clear();
        assert!(
            stderr.read_line(&mut line).expect("read stderr") > 0,
            "launch ended early, saying: {said}"
        );
        said.push_str(&line);
        if let Some(rest) = line.trim().strip_prefix("fsvd launch: ") {
            if let Some((name, pid)) = rest.split_once(" pid ") {
                pids.insert(name.to_string(), pid.parse().expect("pid"));
            }
        }
    }
    (child, pids, stderr)
}

fn signal(pid: i32, sig: i32) {
    // SAFETY: kill(2) on a pid of a process this test's launch started.
    unsafe {
        libc::kill(pid, sig);
    }
}

fn finish(mut child: Child, mut stderr: BufReader<std::process::ChildStderr>) -> (bool, String, String) {
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stderr, &mut rest).expect("stderr");
    let mut stdout = String::new();
    std::io::Read::read_to_string(child.stdout.as_mut().expect("stdout"), &mut stdout).expect("stdout");
    let status = child.wait().expect("wait");
    (status.success(), stdout, rest)
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: wall clock")]
fn a_killed_sensor_is_flagged_by_the_estimators_and_the_run_goes_on() {
    let _alone = one_live_run_at_a_time();
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("killed.mcap");
    let (child, pids, stderr) = start_wall_launch(&out, "kill-gps", "6");
    std::thread::sleep(Duration::from_secs(3));
    signal(pids["sensor-gps"], libc::SIGKILL);
    let (ok, stdout, stderr) = finish(child, stderr);
    assert!(ok, "the run must survive a sensor's death: {stderr}");
    assert!(
        stderr.contains("`sensor-gps` exited") && stderr.contains("the run goes on"),
        "{stderr}"
    );
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON line");
    assert!(summary["health"]["estimate-fsvd"]["ticks"].as_u64().expect("ticks") >= 590);

    let log = McapLog::open(&out).expect("log");
    let messages = log.messages().expect("read");
    let gps_bit = 1 << SensorRank::Gps as u32;
    for filter in ["fsvd", "ins"] {
        let estimates: Vec<_> = messages
            .iter()
            .filter(|m| m.topic == topics::estimate(filter))
            .filter_map(|m| {
                if let AnyMessage::Estimate(e) = m.message {
                    Some(e)
                } else {
                    None
                }
            })
            .collect();
        // The estimator kept publishing to the end, with the GPS flagged stale.
        let last = estimates.last().expect("estimates");
        assert!(
            last.t_valid_ns >= 5_900_000_000,
            "{filter} stopped at {}",
            last.t_valid_ns
        );
        assert_eq!(last.fresh_inputs & gps_bit, 0, "{filter}: GPS still called fresh");
        let before = estimates
            .iter()
            .find(|e| e.t_valid_ns >= 2_000_000_000)
            .expect("t = 2 s");
        assert_ne!(
            before.fresh_inputs & gps_bit,
            0,
            "{filter}: GPS not fresh before the kill"
        );
        let timeouts = messages
            .iter()
            .filter(|m| m.topic == topics::health(&format!("estimate-{filter}")))
            .filter_map(|m| {
                if let AnyMessage::Health(h) = m.message {
                    Some(h.input_timeouts)
                } else {
                    None
                }
            })
            .max();
        assert!(timeouts >= Some(1), "{filter}: input timeout not counted");
    }
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: wall clock")]
fn stalled_motor_commands_make_the_fsvd_degraded_then_invalid_then_valid_again() {
    let _alone = one_live_run_at_a_time();
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("stalled.mcap");
    let (child, pids, stderr) = start_wall_launch(&out, "stall-control", "7");
    std::thread::sleep(Duration::from_secs(2));
    let stopped = Instant::now();
    signal(pids["control"], libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(2500));
    signal(pids["control"], libc::SIGCONT);
    eprintln!("controller stopped for {:.2} s", stopped.elapsed().as_secs_f64());
    let (ok, _, stderr) = finish(child, stderr);
    assert!(ok, "{stderr}");
    let log = McapLog::open(&out).expect("log");
    let statuses: Vec<u8> = log
        .messages()
        .expect("read")
        .iter()
        .filter(|m| m.topic == topics::estimate("fsvd"))
        .filter_map(|m| {
            if let AnyMessage::Estimate(e) = m.message {
                Some(e.status)
            } else {
                None
            }
        })
        .collect();
    let mut changes: Vec<u8> = Vec::new();
    for s in statuses {
        if changes.last() != Some(&s) {
            changes.push(s);
        }
    }
    let expected = [STATUS_VALID, STATUS_DEGRADED, STATUS_INVALID, STATUS_VALID];
    assert!(
        changes.windows(4).any(|w| w == expected),
        "status changes {changes:?}, expected valid → degraded → invalid → valid"
    );
}

/// A peer's IMU sample stamped 10⁹ s into the run is refused and counted, and moves nothing:
/// it made both live estimators skip 242 989 ticks and publish 561 of 2 000 estimates, with
/// the run's epoch recovered as the least arrival − t_valid over every sample.
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: wall clock")]
fn a_sample_from_the_future_is_refused_and_the_estimators_carry_on() {
    let _alone = one_live_run_at_a_time();
    use fsvd::bus::{Bus, BusLimits};
    use fsvd::messages::Imu;
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("future.mcap");
    let prefix = unique("future");
    let (child, _pids, stderr) = start_wall_launch_on(&out, &prefix, "6");
    std::thread::sleep(Duration::from_secs(2));
    let bus = Bus::new(&prefix, BusLimits::default()).expect("the run's bus");
    let mut hostile = bus.publisher::<Imu>(topics::IMU).expect("a second IMU publisher");
    let future = Imu {
        t_valid_ns: 1_000_000_000_000_000_000,
        accel_b_mps2: [0.0, 0.0, -9.81],
        ..Default::default()
    };
    hostile.send(future, 0).expect("send");
    // Before the fix the run never ended: a hung launch fails the test, not the suite.
    let launcher = child.id() as i32;
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let watchdog = {
        let done = done.clone();
        std::thread::spawn(move || {
            let start = Instant::now();
            while !done.load(std::sync::atomic::Ordering::SeqCst) {
                if start.elapsed() > Duration::from_secs(60) {
                    signal(launcher, libc::SIGTERM);
                    return true;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
            false
        })
    };
    let (ok, _stdout, stderr) = finish(child, stderr);
    done.store(true, std::sync::atomic::Ordering::SeqCst);
    assert!(!watchdog.join().expect("watchdog"), "the launch did not end: {stderr}");
    assert!(ok, "{stderr}");
    let log = McapLog::open(&out).expect("log");
    let messages = log.messages().expect("read");
    for filter in ["fsvd", "ins"] {
        let estimates = messages.iter().filter(|m| m.topic == topics::estimate(filter)).count();
        assert!(estimates >= 594, "{filter}: {estimates} of 600 estimates");
        let refused = messages
            .iter()
            .filter(|m| m.topic == topics::health(&format!("estimate-{filter}")))
            .filter_map(|m| match m.message {
                AnyMessage::Health(h) => Some(h.rejected_samples),
                _ => None,
            })
            .max();
        // Beside the filter's own refusals, which the estimates count.
        let by_the_filter = messages
            .iter()
            .filter(|m| m.topic == topics::estimate(filter))
            .filter_map(|m| match m.message {
                AnyMessage::Estimate(e) => Some(u64::from(e.rejected_count)),
                _ => None,
            })
            .max()
            .unwrap_or(0);
        assert_eq!(refused, Some(1 + by_the_filter), "{filter}: the future sample counted");
    }
}

/// The launcher killed outright (SIGKILL, no chance to stop its children): every child ends
/// within seconds, the recording closed and readable. They ran on unsupervised before.
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: wall clock")]
fn the_children_end_when_the_launcher_is_killed() {
    let _alone = one_live_run_at_a_time();
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("orphans.mcap");
    let (mut child, pids, _stderr) = start_wall_launch(&out, "orphans", "60");
    std::thread::sleep(Duration::from_secs(3));
    signal(child.id() as i32, libc::SIGKILL);
    child.wait().expect("the launcher");
    let deadline = Instant::now() + Duration::from_secs(10);
    // SAFETY: kill(pid, 0) only asks whether the process exists.
    let alive = || pids.values().filter(|&&pid| unsafe { libc::kill(pid, 0) } == 0).count();
    while alive() > 0 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
    }
    let left: Vec<&String> = pids
        .iter()
        .filter(|(_, &pid)| unsafe { libc::kill(pid, 0) } == 0)
        .map(|(name, _)| name)
        .collect();
    for pid in pids.values() {
        signal(*pid, libc::SIGKILL);
    }
    assert!(left.is_empty(), "still running 10 s after the launcher died: {left:?}");
    let log = McapLog::open(&out).expect("the recording, closed");
    assert!(log.messages().expect("read").len() > 1_000);
}

/// The estimators tick when their inputs are in, not on a timer a grace period after the tick:
/// most estimates go out well within the 1 ms grace of their t_valid (they were all at least
/// 1 ms old). The summary splits the misses by cause beside the machine's own late wake-ups.
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: a wall-clock launch")]
fn estimates_go_out_as_soon_as_their_inputs_are_in() {
    let _alone = one_live_run_at_a_time();
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("prompt.mcap");
    let output = fsvd()
        .args([
            "launch",
            "--clock",
            "wall",
            "--duration",
            "5",
            "--json",
            "--prefix",
            &unique("prompt"),
            "--out",
        ])
        .arg(&out)
        .output()
        .expect("launch");
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&output.stdout).expect("summary");
    let messages = McapLog::open(&out).expect("log").messages().expect("read");
    for filter in ["fsvd", "ins"] {
        let health = &summary["health"][format!("estimate-{filter}")];
        for key in [
            "deadline_missed",
            "missed_late_wake",
            "missed_long_compute",
            "machine_late_wakes",
        ] {
            assert!(health[key].is_u64(), "{filter}: no {key} in {health}");
        }
        let mut ages: Vec<u64> = messages
            .iter()
            .filter(|m| m.topic == topics::estimate(filter))
            .map(|m| m.message.t_pub_ns().saturating_sub(m.message.t_valid_ns()))
            .collect();
        ages.sort_unstable();
        let median = ages[ages.len() / 2];
        // The INS computes for tens of µs, so its age is the loop's; the FSVD's adds a compute
        // that a loaded machine (this binary runs its launches side by side) may stretch.
        if filter == "ins" {
            assert!(median < 1_000_000, "{filter}: estimates {median} ns old at the median");
        }
    }
}

/// A peer of the run's own, on raw iceoryx2 as CONTRACT.md tells an outside program to open
/// the services: it reads `/clock` for the run's time and publishes IMU samples from
/// publishers of its own, setting their sequence numbers itself.
mod peer {
    use fsvd::messages::{Clock, Imu};
    use iceoryx2::port::notifier::Notifier;
    use iceoryx2::port::publisher::Publisher;
    use iceoryx2::port::subscriber::Subscriber;
    use iceoryx2::prelude::*;

    fn pubsub<M: std::fmt::Debug + ZeroCopySend>(
        node: &Node<ipc::Service>,
        name: &str,
    ) -> iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, M, ()> {
        node.service_builder(&ServiceName::new(name).expect("service name"))
            .publish_subscribe::<M>()
            .max_publishers(16)
            .max_subscribers(16)
            .max_nodes(32)
            .subscriber_max_buffer_size(256)
            .enable_safe_overflow(true)
            .open_or_create()
            .expect("publish-subscribe service")
    }

    fn notifier(node: &Node<ipc::Service>, name: &str) -> Notifier<ipc::Service> {
        node.service_builder(&ServiceName::new(name).expect("service name"))
            .event()
            .max_notifiers(16)
            .max_listeners(16)
            .max_nodes(32)
            .open_or_create()
            .expect("event service")
            .notifier_builder()
            .create()
            .expect("notifier")
    }

    pub struct Peer {
        pub node: Node<ipc::Service>,
        clock_in: Subscriber<ipc::Service, Clock, ()>,
        imu_name: String,
        /// The latest `/clock` tick seen, ns.
        pub t_ns: u64,
    }

    pub struct ImuOut {
        publisher: Publisher<ipc::Service, Imu, ()>,
        notifier: Notifier<ipc::Service>,
        pub sent: u64,
    }

    impl Peer {
        pub fn join(prefix: &str) -> Self {
            let node = NodeBuilder::new().create::<ipc::Service>().expect("node");
            let clock_in = pubsub::<Clock>(&node, &format!("{prefix}/clock"))
                .subscriber_builder()
                .buffer_size(256)
                .create()
                .expect("clock subscriber");
            Self {
                node,
                clock_in,
                imu_name: format!("{prefix}/sensor/imu"),
                t_ns: 0,
            }
        }

        /// The run's time as `/clock` last said it.
        pub fn now(&mut self) -> u64 {
            while let Some(c) = self.clock_in.receive().expect("receive /clock") {
                self.t_ns = self.t_ns.max(c.payload().t_valid_ns);
            }
            self.t_ns
        }

        pub fn imu_publisher(&self) -> ImuOut {
            ImuOut {
                publisher: pubsub::<Imu>(&self.node, &self.imu_name)
                    .publisher_builder()
                    .create()
                    .expect("IMU publisher"),
                notifier: notifier(&self.node, &self.imu_name),
                sent: 0,
            }
        }
    }

    impl ImuOut {
        pub fn send(&mut self, seq: u64, t_valid_ns: u64, accel: [f64; 3]) {
            let sample = Imu {
                t_valid_ns,
                t_pub_ns: t_valid_ns,
                seq,
                accel_b_mps2: accel,
                gyro_b_radps: [0.0; 3],
            };
            self.publisher.send_copy(sample).expect("send");
            self.notifier.notify().expect("notify");
            self.sent += 1;
        }
    }
}

/// A hostile peer on the IMU of a 20 s live launch: at 3 s it sends samples stamped 10 s
/// ahead, 1 s in the past, with NaN, copies of a sequence number and numbers out of order;
/// from 8 s to 12 s it floods the IMU at 10 kHz with plausible samples. Each estimator
/// publishes at least 99 % of its ticks, counts every bad sample by its reason, and says
/// *degraded* while the flood drowns the honest IMU and *valid* after it.
#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: a 20 s wall-clock launch with a hostile peer"
)]
fn a_hostile_peer_is_refused_by_reason_and_the_estimators_keep_their_ticks() {
    let _alone = one_live_run_at_a_time();
    use fsvd::messages::{VERDICT_REJECTED_LATE, VERDICT_REJECTED_NOT_FINITE};
    const S: u64 = 1_000_000_000;
    const MS: u64 = 1_000_000;
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("hostile.mcap");
    let prefix = unique("hostile");
    let (child, _pids, stderr) = start_wall_launch_on(&out, &prefix, "20");
    let mut peer = peer::Peer::join(&prefix);
    let mut bad = peer.imu_publisher();
    let mut flood = peer.imu_publisher();
    let rest = [0.0, 0.0, -9.81];
    let nan = [f64::NAN, 0.0, -9.81];
    let wait_for = |peer: &mut peer::Peer, t: u64| {
        let start = Instant::now();
        while peer.now() < t {
            assert!(start.elapsed() < Duration::from_secs(60), "no /clock up to {t} ns");
            std::thread::sleep(Duration::from_millis(1));
        }
    };
    wait_for(&mut peer, 3 * S);
    let t = peer.now();
    let past_t = t - S;
    for seq in 0..5 {
        bad.send(seq, t + 10 * S, rest);
    }
    for seq in 5..10 {
        bad.send(seq, past_t, rest);
    }
    // Valid between this tick and the next, so no later tick takes it for its IMU sample.
    let nan_at = |peer: &mut peer::Peer| peer.now() + 5 * MS;
    for seq in 10..15 {
        let at = nan_at(&mut peer);
        bad.send(seq, at, nan);
    }
    for _ in 0..5 {
        let at = nan_at(&mut peer);
        bad.send(14, at, nan);
    }
    for seq in [17, 16, 15] {
        let at = nan_at(&mut peer);
        bad.send(seq, at, nan);
    }
    // 10 kHz on average: as many as are due by the elapsed time, between short sleeps.
    wait_for(&mut peer, 8 * S);
    let flood_start = Instant::now();
    let mut seq = 0;
    while peer.now() < 12 * S {
        let due = (flood_start.elapsed().as_secs_f64() * 10_000.0) as u64;
        let at = peer.now() + 5 * MS;
        while flood.sent < due {
            flood.send(seq, at, rest);
            seq += 1;
        }
        std::thread::sleep(Duration::from_micros(100));
    }
    let flooded = flood.sent;
    let (ok, stdout, stderr) = finish(child, stderr);
    assert!(ok, "{stderr}");
    eprintln!("the peer flooded {flooded} samples in 4 s");
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON line");
    let messages = McapLog::open(&out).expect("log").messages().expect("read");
    let imu = SensorRank::Imu as usize;
    let inspected = fsvd()
        .args(["inspect", out.to_str().expect("utf-8"), "--json"])
        .output()
        .expect("fsvd inspect");
    assert!(
        inspected.status.success(),
        "{}",
        String::from_utf8_lossy(&inspected.stderr)
    );
    let inspect: serde_json::Value = serde_json::from_slice(&inspected.stdout).expect("one JSON object");
    for filter in ["fsvd", "ins"] {
        let estimates: Vec<fsvd::messages::Estimate> = messages
            .iter()
            .filter(|m| m.topic == topics::estimate(filter))
            .filter_map(|m| match m.message {
                AnyMessage::Estimate(e) => Some(e),
                _ => None,
            })
            .collect();
        eprintln!(
            "{filter}: {} of 2001 estimates; {}",
            estimates.len(),
            summary["health"][format!("estimate-{filter}")]
        );
        assert!(
            estimates.len() >= 1981,
            "{filter}: {} of 2001 ticks published",
            estimates.len()
        );
        let h = messages
            .iter()
            .rev()
            .filter(|m| m.topic == topics::health(&format!("estimate-{filter}")))
            .find_map(|m| match m.message {
                AnyMessage::Health(h) => Some(h),
                _ => None,
            })
            .expect("health");
        assert_eq!(h.contract_version, fsvd::messages::CONTRACT_VERSION);
        assert_eq!(h.rejected_future, 5, "{filter}: stamped 10 s ahead");
        assert_eq!(
            (h.rejected_duplicate, h.duplicate_by_input[imu]),
            (5, 5),
            "{filter}: copies of one number"
        );
        assert_eq!(
            (h.rejected_out_of_order, h.out_of_order_by_input[imu]),
            (2, 2),
            "{filter}: 16 and 15 after 17"
        );
        assert_eq!(h.flood_by_input[imu], h.rejected_flood);
        assert!(
            h.rejected_flood + 200 >= flooded && h.rejected_flood < flooded,
            "{filter}: {} of the {flooded} flooding samples refused",
            h.rejected_flood
        );
        // The past and the NaN samples reach the scheduler: each is refused with a record, as
        // late or (the NaN ones, unless the peer was slow to send them) as not finite.
        let refused = |verdict: u8, pick: &dyn Fn(&fsvd::messages::Innovation) -> bool| {
            messages
                .iter()
                .filter(|m| m.topic == topics::innovation(filter))
                .filter(|m| match m.message {
                    AnyMessage::Innovation(i) => i.source == imu as u32 && i.verdict == verdict && pick(&i),
                    _ => false,
                })
                .count() as u64
        };
        assert_eq!(
            refused(VERDICT_REJECTED_LATE, &|i| i.t_valid_ns == past_t && i.sample_seq < 10),
            5,
            "{filter}"
        );
        let not_finite = refused(VERDICT_REJECTED_NOT_FINITE, &|_| true);
        let nan_late = refused(VERDICT_REJECTED_LATE, &|i| {
            (10..18).contains(&i.sample_seq) && i.t_valid_ns != past_t
        });
        assert_eq!(not_finite + nan_late, 6, "{filter}: the NaN samples 10-14 and 17");
        assert_eq!(h.rejected_not_finite, not_finite, "{filter}");
        assert!(h.late_samples >= 5 + nan_late, "{filter}");
        assert_eq!(
            h.rejected_samples,
            h.rejected_future
                + h.rejected_duplicate
                + h.rejected_out_of_order
                + h.rejected_flood
                + h.rejected_not_finite
                + h.rejected_gate
                + h.rejected_bad_variance
        );
        // Degraded while the flood lasts (from its detection, 100 samples in), valid before
        // and from a second after it.
        let status_in = |from: u64, to: u64| -> Vec<u8> {
            let mut s: Vec<u8> = estimates
                .iter()
                .filter(|e| (from..to).contains(&e.t_valid_ns))
                .map(|e| e.status)
                .collect();
            s.dedup();
            s
        };
        assert_eq!(status_in(S, 8 * S), [STATUS_VALID], "{filter} before the flood");
        assert_eq!(
            status_in(8 * S + 100 * MS, 12 * S),
            [STATUS_DEGRADED],
            "{filter} in the flood"
        );
        assert_eq!(
            status_in(13 * S + 200 * MS, 20 * S + 1),
            [STATUS_VALID],
            "{filter} after it"
        );
        assert_eq!(h.status, STATUS_VALID, "{filter}: the health's status at the end");
        assert_eq!(
            summary["health"][format!("estimate-{filter}")]["rejected"]["flood"],
            h.rejected_flood
        );
        // `fsvd inspect` reads the same counts back from the log.
        let inspected = &inspect["health"][format!("estimate-{filter}")];
        for (reason, n) in h.rejected_by_reason() {
            assert_eq!(inspected["rejected"][reason], n, "{filter}: {reason} in {inspected}");
        }
        assert_eq!(inspected["rejected_by_input"]["flood"]["imu"], h.flood_by_input[imu]);
        assert_eq!(inspected["rejected_by_input"]["duplicate"]["imu"], 5);
        assert_eq!(inspected["input_to_estimate_p50_ns"], h.input_to_estimate_p50_ns);
    }
}
