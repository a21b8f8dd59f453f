//! Test stage: passes frames on, optionally slowly, optionally failing at a given frame.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::bail;
use troupe_graph::stage;
use troupe_schemas::{Frame, FrameSchema};
use troupe_tests::write_pid;

troupe_graph::stage_spec! {
    SPEC: "test-relay", "test stage: forwards frames";
    inputs: FRAMES_IN: FrameSchema = required("frames");
    outputs: FRAMES_OUT: FrameSchema = "frames";
    paths: ;
}

#[derive(serde::Serialize, serde::Deserialize)]
struct Config {
    delay_ms: u64,
    /// Exit with an error at this frame index (-1: never).
    fail_at: i64,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            delay_ms: 0,
            fail_at: -1,
        }
    }
}

fn main() -> ExitCode {
    stage::main(&SPEC, |stage, c: Config| {
        write_pid(&stage.ctx.out_dir, &stage.ctx.stage_id)?;
        stage.for_each_frame(|ctx, joined| {
            let frame: Frame = joined.get(FRAMES_IN)?;
            if joined.key.frame_index as i64 == c.fail_at {
                eprintln!("relay: about to fail on purpose");
                bail!("failing on purpose at frame {}", c.fail_at);
            }
            if c.delay_ms > 0 {
                std::thread::sleep(Duration::from_millis(c.delay_ms));
            }
            ctx.send(FRAMES_OUT, joined.key, joined.timestamp_ns(), &frame)
        })
    })
}
