//! The operating system's part of a wall-clock loop (docs/design.md, "Clocks", "Pitfalls"):
//! CLOCK_MONOTONIC, sleeping on absolute deadlines with `clock_nanosleep(TIMER_ABSTIME)` (the
//! WaitSet's interval wakes up to a millisecond late), and the optional real-time scheduling,
//! memory locking and timer slack, each falling back with a warning where the system does not
//! permit it.

use super::stop_requested;

/// CLOCK_MONOTONIC now, ns.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec we own; CLOCK_MONOTONIC always exists on Linux.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reads `deadline_ns`; returns the time of waking, or `None`
/// when a stop was requested (a signal interrupts the sleep).
pub fn sleep_until_ns(deadline_ns: u64) -> Option<u64> {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: an absolute sleep on a timespec we own; the remainder pointer may be null.
        let rc =
            unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
        if stop_requested() {
            return None;
        }
        // 0: the deadline passed; EINTR: a signal that was not a stop — sleep on.
        if rc != libc::EINTR {
            return Some(monotonic_ns());
        }
    }
}

/// Waits until one of `fds` is readable (its `revents` say which) or CLOCK_MONOTONIC reads
/// `deadline_ns`; returns the time of waking, or `None` when a stop was requested. `ppoll`
/// times out on the high-resolution timer, so the deadline holds to the timer slack (the
/// listeners' own timed wait rounds to the scheduler's tick). Where `ppoll` fails it sleeps to
/// the deadline instead.
pub fn wait_readable_until_ns(fds: &mut [libc::pollfd], deadline_ns: u64) -> Option<u64> {
    loop {
        let now = monotonic_ns();
        if now >= deadline_ns {
            return Some(now);
        }
        let left = deadline_ns - now;
        let ts = libc::timespec {
            tv_sec: (left / 1_000_000_000) as libc::time_t,
            tv_nsec: (left % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: ppoll reads `fds.len()` pollfds we own and writes their `revents`; the
        // signal mask pointer may be null.
        let rc = unsafe { libc::ppoll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, &ts, std::ptr::null()) };
        if stop_requested() {
            return None;
        }
        match rc {
            0 => {}
            n if n > 0 => return Some(monotonic_ns()),
            _ if std::io::Error::last_os_error().raw_os_error() == Some(libc::EINTR) => {}
            _ => return sleep_until_ns(deadline_ns),
        }
    }
}

/// Which of `fds` are readable now, in their `revents`, without waiting.
pub fn poll_readable(fds: &mut [libc::pollfd]) {
    for fd in fds.iter_mut() {
        fd.revents = 0;
    }
    // SAFETY: as in `wait_readable_until_ns`, with a zero timeout.
    unsafe {
        libc::poll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, 0);
    }
}

/// What the loop asks of the operating system; every part is optional.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RealtimeOptions {
    /// SCHED_FIFO priority (1–99) for the calling thread.
    pub fifo_priority: Option<i32>,
    /// Lock every page in memory, so a page fault never stalls a tick.
    pub lock_memory: bool,
    /// The thread's timer slack, ns (the kernel's default is 50 µs).
    pub timer_slack_ns: Option<u64>,
}

/// Applies `options` to the calling thread and process; returns one line per part the system
/// refused (the loop runs on without it).
pub fn apply(options: &RealtimeOptions) -> Vec<String> {
    let mut refused = Vec::new();
    let os_error = || std::io::Error::last_os_error();
    if let Some(priority) = options.fifo_priority {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: sets the calling thread's policy from a parameter we own.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
            refused.push(format!(
                "SCHED_FIFO priority {priority} not permitted ({}): running with normal scheduling",
                os_error()
            ));
        }
    }
    if options.lock_memory {
        // SAFETY: locks the process's current and future pages; no memory is touched.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
            refused.push(format!(
                "memory locking not permitted ({}): pages may be swapped",
                os_error()
            ));
        }
    }
    if let Some(slack) = options.timer_slack_ns {
        // SAFETY: prctl with an integer argument for the calling thread.
        if unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, slack as libc::c_ulong, 0, 0, 0) } != 0 {
            refused.push(format!("timer slack {slack} ns not set ({})", os_error()));
        }
    }
    refused
}

/// Returns the calling thread to normal scheduling: a process that is done with its loop
/// must not tear down its ports at real-time priority while others still tick.
pub fn relinquish() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: sets the calling thread's policy from a parameter we own; failure leaves it as is.
    unsafe {
        libc::sched_setscheduler(0, libc::SCHED_OTHER, &param);
    }
}
