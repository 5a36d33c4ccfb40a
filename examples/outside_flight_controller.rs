//! A flight controller that is not fsvd's, written against CONTRACT.md alone: its own copies
//! of the two message layouts it needs, the raw iceoryx2 API, no fsvd code. It follows the
//! run's `/clock`, and for each tick t_k sends the idle voltages with *landed* set, stamped for
//! t_k + 10 ms — what a controller sends while its vehicle waits on the ground.
//!
//! ```sh
//! cargo run --release --example outside_flight_controller -- PREFIX SECONDS
//! ```

use iceoryx2::port::listener::ListenerWaitError;
use iceoryx2::prelude::*;
use std::time::{Duration, Instant};

/// `fsvd/v2/Clock`, 48 bytes (CONTRACT.md; tests/golden/contract_layout.txt).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("fsvd/v2/Clock")]
#[repr(C)]
struct Clock {
    t_valid_ns: u64,
    t_pub_ns: u64,
    seq: u64,
    tick: u64,
    speed: f64,
    mode: u8,
}

/// `fsvd/v2/MotorCommand`, 104 bytes.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("fsvd/v2/MotorCommand")]
#[repr(C)]
struct MotorCommand {
    t_valid_ns: u64,
    t_pub_ns: u64,
    seq: u64,
    voltage_v: [f64; 4],
    pwm: [f64; 4],
    battery_v: f64,
    landed: u8,
    armed: u8,
    mode: u8,
}

/// The service settings every peer of a run opens with (CONTRACT.md, "Services").
fn pubsub<M: std::fmt::Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, M, ()>, String> {
    node.service_builder(&ServiceName::new(name).map_err(|e| format!("{e:?}"))?)
        .publish_subscribe::<M>()
        .max_publishers(16)
        .max_subscribers(16)
        .max_nodes(32)
        .subscriber_max_buffer_size(256)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| format!("{name}: {e:?}"))
}

fn event(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, String> {
    node.service_builder(&ServiceName::new(name).map_err(|e| format!("{e:?}"))?)
        .event()
        .max_notifiers(16)
        .max_listeners(16)
        .max_nodes(32)
        .open_or_create()
        .map_err(|e| format!("{name}: {e:?}"))
}

/// The idle voltage of the reference vehicle's controller (config/controller.toml).
const IDLE_V: f64 = 3.0;
const BATTERY_V: f64 = 12.0;

fn run(prefix: &str, seconds: f64) -> Result<u64, String> {
    let node = NodeBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| format!("{e:?}"))?;
    let clock_name = format!("{prefix}/clock");
    let command_name = format!("{prefix}/cmd/motor_voltage");
    let clock_in = pubsub::<Clock>(&node, &clock_name)?
        .subscriber_builder()
        .buffer_size(256)
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let clock_wake = event(&node, &clock_name)?
        .listener_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let command_out = pubsub::<MotorCommand>(&node, &command_name)?
        .publisher_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let command_notify = event(&node, &command_name)?
        .notifier_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let started = Instant::now();
    let mut seq = 0u64;
    let end_ns = (seconds * 1e9) as u64;
    loop {
        match clock_wake.timed_wait(|_| {}, Duration::from_millis(100)) {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
            Err(e) => return Err(format!("{e:?}")),
        }
        while let Some(sample) = clock_in.receive().map_err(|e| format!("{e:?}"))? {
            let t_k = sample.payload().t_valid_ns;
            let command = MotorCommand {
                t_valid_ns: t_k + 10_000_000,
                t_pub_ns: sample.payload().t_pub_ns,
                seq,
                voltage_v: [IDLE_V; 4],
                pwm: [f64::NAN; 4],
                battery_v: BATTERY_V,
                landed: 1,
                armed: 1,
                mode: 0,
            };
            command_out.send_copy(command).map_err(|e| format!("{e:?}"))?;
            command_notify.notify().map_err(|e| format!("{e:?}"))?;
            seq += 1;
            if t_k >= end_ns {
                return Ok(seq);
            }
        }
        if started.elapsed() > Duration::from_secs_f64(seconds + 30.0) {
            return Err(format!("no /clock on {clock_name} to the end of the run"));
        }
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (Some(prefix), Some(seconds)) = (args.get(1), args.get(2).and_then(|s| s.parse::<f64>().ok())) else {
        eprintln!("usage: outside_flight_controller PREFIX SECONDS");
        std::process::exit(2);
    };
    match run(prefix, seconds) {
        Ok(sent) => println!("sent {sent} commands"),
        Err(e) => {
            eprintln!("outside_flight_controller: {e}");
            std::process::exit(1);
        }
    }
}
