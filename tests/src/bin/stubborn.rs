//! Test stage: ignores SIGTERM (logging that it did), as a hung stage would, so that the launcher
//! must escalate to SIGKILL. It ends by itself after `ignore.for_s` seconds, so that a broken test
//! never leaves it behind for long.

use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use troupe_graph::stage;
use troupe_schemas::FrameSchema;
use troupe_tests::write_pid;

troupe_graph::stage_spec! {
    SPEC: "test-stubborn", "test stage: holds an input open and ignores SIGTERM";
    inputs: FRAMES: FrameSchema = required("frames");
    outputs: ;
    paths: ;
}

#[derive(Default, serde::Serialize, serde::Deserialize)]
struct Config {
    ignore: Ignore,
}

/// A nested table, so that a graph setting only `ignore.for_s` also shows that the stage's other
/// nested default (`ignore.sigterm`) survives the merge.
#[derive(serde::Serialize, serde::Deserialize)]
struct Ignore {
    sigterm: bool,
    for_s: u64,
}

impl Default for Ignore {
    fn default() -> Self {
        Self {
            sigterm: true,
            for_s: 60,
        }
    }
}

static GOT_SIGTERM: AtomicBool = AtomicBool::new(false);

extern "C" fn on_sigterm(_: libc::c_int) {
    GOT_SIGTERM.store(true, Ordering::Relaxed);
}

fn main() -> ExitCode {
    stage::main(&SPEC, |stage, c: Config| {
        if c.ignore.sigterm {
            // replaces the runtime's handler, which would ask the stage to stop
            // SAFETY: the handler only stores to an atomic.
            unsafe {
                let mut action: libc::sigaction = std::mem::zeroed();
                action.sa_sigaction = on_sigterm as *const () as usize;
                libc::sigemptyset(&mut action.sa_mask);
                libc::sigaction(libc::SIGTERM, &action, std::ptr::null_mut());
            }
        }
        write_pid(&stage.ctx.out_dir, &stage.ctx.stage_id)?;
        let start = Instant::now();
        let mut told = false;
        while start.elapsed() < Duration::from_secs(c.ignore.for_s) && !stage.ctx.stopping() {
            if GOT_SIGTERM.load(Ordering::Relaxed) && !told {
                eprintln!("stubborn: got SIGTERM; ignoring it");
                told = true;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(())
    })
}
