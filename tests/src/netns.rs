//! Two "hosts" on one machine: two network namespaces joined by a veth pair, `10.213.77.1/24` in the
//! first and `10.213.77.2/24` in the second (addresses that exist only inside them). Used by the
//! cross-host tests (`tests/tests/zenoh.rs`) and the cross-host edge bench
//! (`graph/benches/zenoh_edge.rs`). Needs root and iproute2 (`ip netns add`); the namespaces and the
//! veth pair are removed on drop.

use std::io::Write;
use std::path::Path;
use std::process::Command;

pub const FIRST_ADDRESS: &str = "10.213.77.1";
pub const SECOND_ADDRESS: &str = "10.213.77.2";

/// Two network namespaces joined by a veth pair, removed on drop.
pub struct TwoHosts {
    pub first: String,
    pub second: String,
    /// The veth pair's ends, in the first and in the second namespace.
    links: (String, String),
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("cannot run `ip` (iproute2): {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`ip {}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

impl TwoHosts {
    /// Makes the namespaces (named after this process, so that runs at once never meet).
    pub fn new(tag: &str) -> Result<Self, String> {
        // unique per process and per call: tests of one binary run at once
        static MADE: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = MADE.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let pid = std::process::id();
        // veth names: at most 15 bytes
        let (va, vb) = (format!("t{pid}x{n}a"), format!("t{pid}x{n}b"));
        let hosts = Self {
            first: format!("troupe-{tag}-{pid}-{n}-a"),
            second: format!("troupe-{tag}-{pid}-{n}-b"),
            links: (va.clone(), vb.clone()),
        };
        ip(&["netns", "add", &hosts.first])?;
        ip(&["netns", "add", &hosts.second])?;
        ip(&[
            "link",
            "add",
            &va,
            "netns",
            &hosts.first,
            "type",
            "veth",
            "peer",
            "name",
            &vb,
            "netns",
            &hosts.second,
        ])?;
        for (ns, dev, addr) in [
            (&hosts.first, &va, FIRST_ADDRESS),
            (&hosts.second, &vb, SECOND_ADDRESS),
        ] {
            ip(&["-n", ns, "addr", "add", &format!("{addr}/24"), "dev", dev])?;
            ip(&["-n", ns, "link", "set", dev, "up"])?;
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
        }
        Ok(hosts)
    }

    fn command_in(ns: &str, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns]).arg(program);
        c
    }

    /// `program` to be run in the first namespace (`ip netns exec` execs it: same pid).
    pub fn command_in_first(&self, program: &Path) -> Command {
        Self::command_in(&self.first, program)
    }

    pub fn command_in_second(&self, program: &Path) -> Command {
        Self::command_in(&self.second, program)
    }

    /// Cuts the network between the two: both ends of the veth pair down (no connection is
    /// closed; packets just stop).
    pub fn cut(&self) -> Result<(), String> {
        ip(&["-n", &self.first, "link", "set", &self.links.0, "down"])?;
        ip(&["-n", &self.second, "link", "set", &self.links.1, "down"])
    }
}

impl Drop for TwoHosts {
    fn drop(&mut self) {
        // deleting a namespace deletes the veth end inside it, and so the pair
        ip(&["netns", "del", &self.first]).ok();
        ip(&["netns", "del", &self.second]).ok();
    }
}

/// The two hosts, or `None` after saying on stderr (not captured by the test harness) why the
/// test `name` is skipped. With `TROUPE_REQUIRE_NETNS=1` a missing namespace fails instead.
pub fn skip_without_netns(name: &str) -> Option<TwoHosts> {
    match TwoHosts::new("zt") {
        Ok(h) => Some(h),
        Err(why) => {
            if std::env::var("TROUPE_REQUIRE_NETNS").is_ok_and(|v| v == "1") {
                panic!("{name}: cannot create network namespaces: {why}");
            }
            writeln!(
                std::io::stderr(),
                "SKIPPED {name}: cannot create two network namespaces ({why}); it needs root and iproute2"
            )
            .ok();
            None
        }
    }
}

/// Pids of the processes still running as stages of run `run_id` (their `TROUPE_LAUNCH` names it).
pub fn processes_of_run(run_id: &str) -> Vec<i32> {
    let needle = format!("\"run_id\":\"{run_id}\"");
    let mut found = Vec::new();
    if let Ok(entries) = std::fs::read_dir("/proc") {
        for e in entries.flatten() {
            let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
                continue;
            };
            if let Ok(env) = std::fs::read(e.path().join("environ")) {
                if String::from_utf8_lossy(&env).contains(&needle) {
                    found.push(pid);
                }
            }
        }
    }
    found
}
