//! Stop requests: SIGINT and SIGTERM set one flag, which the stage runtime, the launcher and the
//! tools that run a graph (`troupe eval`, `troupe perturb`) poll so that they stop cleanly.

use std::os::unix::process::CommandExt;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_stop_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

/// From now on SIGINT and SIGTERM set the stop flag instead of ending the process.
pub fn catch_stop_signals() {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        let mut action: libc::sigaction = std::mem::zeroed();
        action.sa_sigaction = on_stop_signal as *const () as usize;
        libc::sigemptyset(&mut action.sa_mask);
        libc::sigaction(libc::SIGINT, &action, std::ptr::null_mut());
        libc::sigaction(libc::SIGTERM, &action, std::ptr::null_mut());
    }
}

/// Whether SIGINT or SIGTERM has arrived since [`catch_stop_signals`].
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// The flag itself, for waits that take one.
pub fn stop_flag() -> &'static AtomicBool {
    &STOP
}

/// Makes the child that `cmd` starts a process group of its own (a Ctrl-C in the terminal then
/// reaches only this process, which stops the child in order) and sends it SIGTERM when this
/// process dies, even by SIGKILL (`PR_SET_PDEATHSIG`; strictly: when the thread that started it
/// ends, so start children from a thread that outlives them).
pub fn stop_with_this_process(cmd: &mut Command) {
    cmd.process_group(0);
    // SAFETY: prctl is async-signal-safe.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        });
    }
}
