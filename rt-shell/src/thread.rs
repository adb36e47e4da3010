//! The control thread's setup: SCHED_FIFO, CPU affinity, no timer slack, a pre-faulted stack;
//! and the process's `mlockall`.
//!
//! What the system refuses (no CAP_SYS_NICE, no CAP_IPC_LOCK, a CPU that does not exist) is a
//! warning the caller logs, never an error: the loop still runs, with normal scheduling.

/// How the control thread runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RtThreadConfig {
    /// SCHED_FIFO priority (1-99); 0 = normal scheduling.
    pub priority: u8,
    /// Pin the thread to this CPU.
    pub cpu: Option<usize>,
    /// Stack bytes touched before the loop starts, so no page fault hits the loop.
    pub prefault_stack_bytes: usize,
}

/// The stack the control thread is spawned with \[bytes\]; `prefault_stack_bytes` must fit.
pub const STACK_BYTES: usize = 1 << 20;

/// What [`enter`] set up on the calling thread.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtThreadState {
    /// SCHED_FIFO at the configured priority.
    pub sched_fifo: bool,
    /// Pinned to the configured CPU.
    pub pinned: bool,
    /// What was refused, for the log.
    pub warnings: Vec<String>,
}

/// Locks the process's memory, present and future (`mlockall`); a warning if refused.
pub fn lock_memory() -> Option<String> {
    // SAFETY: plain syscall, no pointers.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    (rc != 0).then(|| {
        format!(
            "mlockall not permitted ({}); memory may be paged (grant CAP_IPC_LOCK or \
             LimitMEMLOCK=infinity)",
            std::io::Error::last_os_error()
        )
    })
}

/// Sets up the calling thread as the control thread.
pub fn enter(cfg: &RtThreadConfig) -> RtThreadState {
    let mut st = RtThreadState::default();
    // Timer slack (50 us by default for SCHED_OTHER) would delay every ppoll deadline.
    // SAFETY: plain prctl on the calling thread.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    if let Some(cpu) = cfg.cpu {
        // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET bounds-checks by its type.
        let rc = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if cpu < libc::CPU_SETSIZE as usize {
                libc::CPU_SET(cpu, &mut set);
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
            } else {
                -1
            }
        };
        if rc == 0 {
            st.pinned = true;
        } else {
            st.warnings.push(format!(
                "CPU affinity {cpu} refused ({}); the control thread may migrate",
                std::io::Error::last_os_error()
            ));
        }
    }
    if cfg.priority > 0 {
        match set_scheduler(libc::SCHED_FIFO, cfg.priority) {
            Ok(()) => st.sched_fifo = true,
            Err(e) => st.warnings.push(format!(
                "SCHED_FIFO priority {} not permitted ({e}); running with normal scheduling \
                 (grant CAP_SYS_NICE or LimitRTPRIO)",
                cfg.priority
            )),
        }
    }
    prefault_stack(cfg.prefault_stack_bytes.min(STACK_BYTES / 2));
    st
}

/// The SCHED_FIFO priority the calling thread was started with (`chrt -f P cmd`), after
/// which the calling thread is back at SCHED_OTHER: call it first in `main`, before any
/// thread is spawned, so only the control thread (given that priority) runs real-time, and
/// the log and telemetry threads, which would inherit it, do not.
pub fn take_inherited_priority() -> Option<u8> {
    // SAFETY: plain syscalls on the calling thread with a valid parameter struct.
    let (policy, prio) = unsafe {
        let mut p = libc::sched_param { sched_priority: 0 };
        (libc::sched_getscheduler(0), {
            libc::sched_getparam(0, &mut p);
            p.sched_priority
        })
    };
    if policy != libc::SCHED_FIFO && policy != libc::SCHED_RR {
        return None;
    }
    set_scheduler(libc::SCHED_OTHER, 0).ok()?;
    u8::try_from(prio).ok().filter(|p| *p > 0)
}

/// Back to SCHED_OTHER once the loop is over, so what follows (joining, flushing logs) does
/// not hold a CPU at real-time priority.
pub fn leave() -> Option<String> {
    set_scheduler(libc::SCHED_OTHER, 0)
        .err()
        .map(|e| format!("leaving SCHED_FIFO failed ({e})"))
}

/// `sched_setscheduler` for the calling thread.
fn set_scheduler(policy: libc::c_int, priority: u8) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: plain syscall on the calling thread with a valid parameter struct.
    let rc = unsafe { libc::sched_setscheduler(0, policy, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Touches `bytes` of stack below the caller's frame (in 4 KiB steps of a 64 KiB buffer per
/// call), so with `mlockall(MCL_FUTURE)` those pages are resident before the loop starts.
#[inline(never)]
fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 64 * 1024;
    let mut buf = [0u8; CHUNK];
    for i in (0..CHUNK).step_by(4096) {
        // SAFETY: in bounds; a volatile write the optimiser cannot remove.
        unsafe { std::ptr::write_volatile(buf.as_mut_ptr().add(i), 1) };
    }
    std::hint::black_box(&buf);
    if bytes > CHUNK {
        prefault_stack(bytes - CHUNK);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unprivileged_requests_are_warnings_and_the_stack_is_touched() {
        let h = std::thread::Builder::new()
            .stack_size(STACK_BYTES)
            .spawn(|| {
                enter(&RtThreadConfig {
                    priority: 0,
                    cpu: Some(100_000),
                    prefault_stack_bytes: 256 * 1024,
                })
            })
            .unwrap();
        let st = h.join().unwrap();
        assert!(!st.sched_fifo && !st.pinned);
        assert_eq!(st.warnings.len(), 1, "{:?}", st.warnings);
        assert!(st.warnings[0].contains("CPU affinity 100000"));
    }
}
