//! The process's CPU time (all threads), for the bench and the `dump_maps` example (included
//! by both with `#[path]`: the clock is measurement tooling, not part of the library).

use std::time::Duration;

/// `CLOCK_PROCESS_CPUTIME_ID` (Linux, and the other Unixes this runs on).
pub fn process_cpu_time() -> Duration {
    #[repr(C)]
    struct Timespec {
        sec: i64,
        nsec: i64,
    }
    extern "C" {
        fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
    }
    let mut ts = Timespec { sec: 0, nsec: 0 };
    // SAFETY: CLOCK_PROCESS_CPUTIME_ID (2) into a valid timespec
    unsafe { clock_gettime(2, &mut ts) };
    Duration::new(ts.sec as u64, ts.nsec as u32)
}
