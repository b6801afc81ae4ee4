//! A node's real-time settings, as ros2_control's controller_manager names them:
//! `cpu_affinity` (the cores the process runs on), `thread_priority` (SCHED_FIFO priority
//! of the control thread, 0: the normal scheduler) and `lock_memory` (`mlockall`, no page
//! faults in the loop).
//!
//! Why the controller wants them (docs/benchmarks.md, "ROS graph"): with five nodes and
//! DDS threads sharing 2 cores, the controller's answer waits behind whatever runs when its
//! state arrives, and p99 state -> targets was 2.0-2.4 ms; on a core of its own at FIFO
//! priority the same stack answers at p99 ~0.3 ms.
//!
//! A setting the system refuses for lack of privilege (FIFO and mlockall need root,
//! CAP_SYS_NICE / CAP_IPC_LOCK or an rtprio / memlock limit) is reported and the node runs
//! on without it: a robot is better controlled late than not at all. A setting that cannot
//! be right on this machine (a core it does not have, a priority outside 1..99) is an error.

use serde::{Deserialize, Serialize};

/// The real-time parameters of a node (defaults: none of them).
#[derive(Clone, Debug, Default, PartialEq, Deserialize, Serialize)]
pub struct RealtimeSettings {
    /// Cores (as `taskset -c` numbers them) the whole process runs on; empty: any.
    pub cpu_affinity: Vec<usize>,
    /// SCHED_FIFO priority (1..=99) of the calling (control) thread; 0: the normal scheduler.
    pub thread_priority: i32,
    /// Lock the process's memory (`mlockall`, current and future pages).
    pub lock_memory: bool,
}

/// The cores this process may run on now (the calling thread's mask), ascending.
pub fn allowed_cpus() -> Result<Vec<usize>, String> {
    thread_affinity(0)
}

/// The affinity of one thread (`tid` 0: the calling thread).
pub fn thread_affinity(tid: i32) -> Result<Vec<usize>, String> {
    // SAFETY: `set` is a plain bit mask sized as the call is told.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(tid, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Err(format!("sched_getaffinity({tid}): {}", std::io::Error::last_os_error()));
        }
        Ok((0..libc::CPU_SETSIZE as usize).filter(|&c| libc::CPU_ISSET(c, &set)).collect())
    }
}

/// Pin one thread (`tid` 0: the calling thread) to `cpus`.
pub fn pin_thread(tid: i32, cpus: &[usize]) -> Result<(), String> {
    // SAFETY: as in `thread_affinity`; every index is below CPU_SETSIZE (checked by the caller's
    // validation, and again here).
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus {
            if c >= libc::CPU_SETSIZE as usize {
                return Err(format!("core {c} is beyond what an affinity mask holds"));
            }
            libc::CPU_SET(c, &mut set);
        }
        if libc::sched_setaffinity(tid, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(format!("sched_setaffinity({tid}, {cpus:?}): {}", std::io::Error::last_os_error()));
        }
    }
    Ok(())
}

impl RealtimeSettings {
    /// Refuse what cannot be right here, naming the parameter.
    pub fn validate(&self) -> Result<(), String> {
        if !(0..=99).contains(&self.thread_priority) {
            return Err(format!(
                "parameter thread_priority must be 0 (the normal scheduler) or a SCHED_FIFO priority 1..99, got {}",
                self.thread_priority
            ));
        }
        if !self.cpu_affinity.is_empty() {
            let allowed = allowed_cpus()?;
            if let Some(c) = self.cpu_affinity.iter().find(|c| !allowed.contains(c)) {
                return Err(format!("parameter cpu_affinity names core {c}, which this process may not use (it may use {allowed:?})"));
            }
        }
        Ok(())
    }

    /// Apply the settings to this process: the affinity to every thread it has now (threads
    /// started later inherit it), the FIFO priority to the calling thread only (call it from
    /// the control loop's thread, after the middleware started its threads, which stay on the
    /// normal scheduler), the memory lock to the process. Returns one line per setting
    /// applied or refused by the system; `Err` only for settings [`validate`](Self::validate)
    /// refuses.
    pub fn apply(&self) -> Result<Vec<String>, String> {
        self.validate()?;
        let mut report = Vec::new();
        if !self.cpu_affinity.is_empty() {
            let mut pinned = 0;
            let tasks = std::fs::read_dir("/proc/self/task").map_err(|e| format!("/proc/self/task: {e}"))?;
            for t in tasks.flatten() {
                if let Some(tid) = t.file_name().to_str().and_then(|s| s.parse::<i32>().ok()) {
                    // A thread that ended since the listing is no error.
                    if pin_thread(tid, &self.cpu_affinity).is_ok() {
                        pinned += 1;
                    }
                }
            }
            report.push(format!("real-time: {pinned} threads pinned to cores {:?}", self.cpu_affinity));
        }
        if self.thread_priority > 0 {
            let param = libc::sched_param { sched_priority: self.thread_priority };
            // SAFETY: a plain syscall on the calling thread with a valid parameter struct.
            if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
                report.push(format!("real-time: control thread on SCHED_FIFO priority {}", self.thread_priority));
            } else {
                report.push(format!(
                    "real-time: refused SCHED_FIFO priority {} ({}): running on the normal scheduler; it needs root, \
                     CAP_SYS_NICE or an rtprio limit (limits.conf), or set thread_priority to 0",
                    self.thread_priority,
                    std::io::Error::last_os_error()
                ));
            }
        }
        if self.lock_memory {
            // SAFETY: a plain syscall.
            if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
                report.push("real-time: memory locked (mlockall)".to_string());
            } else {
                report.push(format!(
                    "real-time: refused to lock memory ({}): running unlocked; it needs root, CAP_IPC_LOCK or a memlock \
                     limit, or set lock_memory to false",
                    std::io::Error::last_os_error()
                ));
            }
        }
        Ok(report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn impossible_settings_are_refused_by_name() {
        assert!(RealtimeSettings::default().validate().is_ok());
        let e = RealtimeSettings { thread_priority: 100, ..Default::default() }.validate().unwrap_err();
        assert!(e.contains("thread_priority") && e.contains("100"), "{e}");
        let e = RealtimeSettings { thread_priority: -1, ..Default::default() }.validate().unwrap_err();
        assert!(e.contains("thread_priority"), "{e}");
        let e = RealtimeSettings { cpu_affinity: vec![100_000], ..Default::default() }.validate().unwrap_err();
        assert!(e.contains("cpu_affinity") && e.contains("100000"), "{e}");
    }

    #[test]
    fn pinning_a_thread_is_what_the_kernel_then_reports() {
        // In a thread of its own, so the test binary's other threads keep their cores.
        std::thread::spawn(|| {
            let allowed = allowed_cpus().unwrap();
            let last = *allowed.last().unwrap();
            pin_thread(0, &[last]).unwrap();
            assert_eq!(thread_affinity(0).unwrap(), vec![last]);
            pin_thread(0, &allowed).unwrap();
            assert_eq!(thread_affinity(0).unwrap(), allowed);
        })
        .join()
        .unwrap();
    }
}
