//! What mbbench measures of processes and of the machine: resident memory from
//! `/proc/<pid>/status`, the process's and the calling thread's CPU clocks, the load average and
//! the CPU model. /proc is parsed by `procfs` and the clocks are read through `rustix`, so nothing
//! here parses kernel text by hand or calls libc unsafely (DECISIONS 104).

use procfs::Current;
use procfs::process::Process;
use rustix::time::{ClockId, Timespec, clock_gettime};

/// Resident memory of a process from `/proc/<pid>/status`, in bytes.
#[derive(Clone, Copy, Debug, Default)]
pub struct Mem {
    /// `VmRSS`: resident now.
    pub rss: u64,
    /// `VmHWM`: the most resident so far.
    pub hwm: u64,
    /// `RssAnon`: private memory (heap, tensors, replay); what each more process adds.
    pub anon: u64,
    /// `RssFile`: mapped files (mostly libtorch's libraries), shared between processes.
    pub file: u64,
}

impl Mem {
    /// The memory of process `pid`; `None` when it is gone or its status lacks a field.
    pub fn of(pid: u32) -> Option<Mem> {
        Mem::read(&Process::new(i32::try_from(pid).ok()?).ok()?)
    }

    /// The memory of this process.
    pub fn of_self() -> Option<Mem> {
        Mem::read(&Process::myself().ok()?)
    }

    fn read(p: &Process) -> Option<Mem> {
        let s = p.status().ok()?;
        let bytes = |kb: Option<u64>| kb.map(|kb| kb * 1024);
        Some(Mem {
            rss: bytes(s.vmrss)?,
            hwm: bytes(s.vmhwm)?,
            anon: bytes(s.rssanon)?,
            file: bytes(s.rssfile)?,
        })
    }

    /// The larger of each field.
    pub fn max(self, o: Mem) -> Mem {
        Mem {
            rss: self.rss.max(o.rss),
            hwm: self.hwm.max(o.hwm),
            anon: self.anon.max(o.anon),
            file: self.file.max(o.file),
        }
    }
}

fn seconds(t: Timespec) -> f64 {
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// User and system CPU time of this process so far (all its threads), in seconds.
pub fn cpu_time() -> f64 {
    seconds(clock_gettime(ClockId::ProcessCPUTime))
}

/// CPU time of the calling thread, in seconds.
pub fn thread_cpu_time() -> f64 {
    seconds(clock_gettime(ClockId::ThreadCPUTime))
}

/// The 1-, 5- and 15-minute load averages (empty if /proc/loadavg is unreadable). The kernel
/// prints two decimals; `procfs` reads them as `f32`, so they are rounded back to two decimals
/// (the JSON rows carry 0.52, not 0.5199999809265137).
pub fn load_average() -> Vec<f64> {
    let Ok(l) = procfs::LoadAverage::current() else { return Vec::new() };
    [l.one, l.five, l.fifteen].map(|x| (f64::from(x) * 100.0).round() / 100.0).to_vec()
}

/// The first CPU's model name from /proc/cpuinfo.
pub fn cpu_model() -> Option<String> {
    procfs::CpuInfo::current().ok()?.model_name(0).map(|m| m.trim().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_has_memory_and_a_cpu_clock() {
        let me = Mem::of_self().expect("/proc/self/status");
        assert!(me.rss > 0 && me.hwm >= me.rss && me.anon > 0, "{me:?}");
        assert_eq!(Mem::of(std::process::id()).map(|m| m.file > 0), Some(true));
        let (p0, t0) = (cpu_time(), thread_cpu_time());
        let mut x = 0u64;
        for i in 0..5_000_000u64 {
            x = std::hint::black_box(x.wrapping_mul(31).wrapping_add(i));
        }
        assert!(thread_cpu_time() > t0 && cpu_time() > p0, "{x}");
        assert!(cpu_time() >= thread_cpu_time());
    }

    #[test]
    fn load_averages_have_two_decimals() {
        let load = load_average();
        assert_eq!(load.len(), 3);
        for x in load {
            assert!(x >= 0.0 && (x * 100.0 - (x * 100.0).round()).abs() < 1e-6, "{x}");
            assert!(format!("{x}").split('.').nth(1).map_or(0, str::len) <= 2, "{x}");
        }
    }
}
