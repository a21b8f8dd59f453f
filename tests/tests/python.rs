//! Python stages (the `troupe-stage` SDK in `python/`) among Rust stages, over real shared memory:
//! every schema in both directions byte for byte, the Python contact stage against the Rust one
//! (with the part masks' 2D adjacency off and on), and the failures a user meets (a raising stage,
//! a wrong schema version, a missing `.py` file).
//! The Python is the repository's `.venv`, which set-up makes (`tools/python-env.sh`).

mod common;

use std::path::PathBuf;

use common::*;

fn python_dir() -> PathBuf {
    repo_root().join("python")
}

/// A test stage of `python/tests/stages/`, as a graph's `exec`.
fn py_stage(name: &str) -> String {
    python_dir()
        .join("tests/stages")
        .join(name)
        .to_string_lossy()
        .into_owned()
}

const ALL: [(&str, &str); 5] = [
    ("frames", "FRAM"),
    ("people", "PEOP"),
    ("meshes", "MESH"),
    ("contacts", "CONT"),
    ("scene", "SCEN"),
];

fn inputs_from(stage: &str) -> String {
    let list: Vec<String> = ALL
        .iter()
        .map(|(port, _)| format!("{port} = \"{stage}.{port}\""))
        .collect();
    format!("inputs = {{ {} }}", list.join(", "))
}

fn assert_all_intact(report: &troupe_tests::CheckReport, count: u64) {
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    for (_, schema) in ALL {
        assert_eq!(
            report.intact.get(schema),
            Some(&count),
            "{schema}: {:?}",
            report.intact
        );
    }
}

#[test]
fn schemas_json_is_what_the_rust_definitions_print() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_troupe-schemas-json"))
        .output()
        .expect("run troupe-schemas-json");
    assert!(out.status.success());
    let printed: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let path = python_dir().join("troupe_stage/schemas.json");
    let text = std::fs::read_to_string(&path).expect("schemas.json");
    let copy: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    assert!(
        printed == copy,
        "{} is stale: a message's wire form changed in Rust and not for Python; refresh it with \
         `cargo run -p troupe-tests --bin troupe-schemas-json > python/troupe_stage/schemas.json` \
         and check the Python readers' shapes (python/troupe_stage/messages.py)",
        path.display()
    );
}

#[test]
fn a_python_relay_passes_every_schema_between_rust_stages_byte_for_byte() {
    // Rust emit -> Python relay (each message decoded into numpy views, written into a new loan)
    // -> Rust check, which compares every array with the known content
    let graph = format!(
        "[[stage]]\nid = \"emit\"\nexec = \"troupe-test-emit\"\nconfig = {{ count = 20 }}\n\n\
         [[stage]]\nid = \"relay\"\nexec = {:?}\n{}\n\n\
         [[stage]]\nid = \"check\"\nexec = \"troupe-test-check\"\n{}\n",
        py_stage("relay.py"),
        inputs_from("emit"),
        inputs_from("relay"),
    );
    let run = run_graph_ok(&graph, &[]);
    assert_all_intact(&read_report(&run.out, "check"), 20);
    assert_logged(&run.result, &["relay 20"]);
    assert_cleaned_up(&run.result, &run.out);
}

#[test]
fn python_stages_emit_to_and_check_what_rust_stages_send() {
    // Python emit -> Rust check, and Rust emit -> Python check, in one run
    let graph = format!(
        "[[stage]]\nid = \"emit_py\"\nexec = {:?}\n\n\
         [[stage]]\nid = \"check\"\nexec = \"troupe-test-check\"\n{}\n\n\
         [[stage]]\nid = \"emit\"\nexec = \"troupe-test-emit\"\nconfig = {{ count = 20 }}\n\n\
         [[stage]]\nid = \"check_py\"\nexec = {:?}\n{}\n",
        py_stage("emit.py"),
        inputs_from("emit_py"),
        py_stage("check.py"),
        inputs_from("emit"),
    );
    let run = run_graph_ok(&graph, &[]);
    assert_all_intact(&read_report(&run.out, "check"), 20);
    assert_all_intact(&read_report(&run.out, "check_py"), 20);
    assert_cleaned_up(&run.result, &run.out);
}

#[test]
fn large_frames_cross_a_python_relay() {
    // 2048 x 2048 RGB, 12 MiB a message: the shared memory grows from 64 KiB on both sides
    let graph = format!(
        "[[stage]]\nid = \"emit\"\nexec = \"troupe-test-emit\"\nconfig = {{ count = 3, width = 2048, height = 2048 }}\n\n\
         [[stage]]\nid = \"relay\"\nexec = {:?}\ninputs.frames = \"emit.frames\"\n\n\
         [[stage]]\nid = \"check\"\nexec = \"troupe-test-check\"\ninputs.frames = \"relay.frames\"\n",
        py_stage("relay.py"),
    );
    let run = run_graph_ok(&graph, &[]);
    let report = read_report(&run.out, "check");
    assert_eq!(report.intact.get("FRAM"), Some(&3), "{report:?}");
}

#[test]
fn a_python_stage_under_latest_keeps_up_with_a_fast_producer_and_still_ends() {
    let graph = emit_and(
        "count = 200",
        "check",
        &py_stage("check.py"),
        "config = { delay_ms = 20 }\ninputs.frames = { from = \"emit.frames\", policy = \"latest\", depth = 1 }",
    );
    let run = run_graph_ok(&graph, &[]);
    let report = read_report(&run.out, "check");
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    let n = report.frames.len();
    assert!(
        (1..200).contains(&n),
        "latest should skip frames of a fast producer, got {n}"
    );
    assert!(
        report.frames.windows(2).all(|w| w[0] < w[1]),
        "frames out of order: {:?}",
        report.frames
    );
}

#[test]
fn a_python_stage_that_raises_is_named_with_its_traceback() {
    let graph = format!(
        "[[stage]]\nid = \"emit\"\nexec = \"troupe-test-emit\"\nconfig = {{ count = 50 }}\n\n\
         [[stage]]\nid = \"relay\"\nexec = {:?}\nconfig = {{ fail_at = 3 }}\ninputs.frames = \"emit.frames\"\n\n\
         [[stage]]\nid = \"check\"\nexec = \"troupe-test-check\"\ninputs.frames = \"relay.frames\"\n",
        py_stage("relay.py"),
    );
    let run = run_graph(&graph, &[]);
    assert_failed(
        &run.result,
        &[
            "stage `relay` failed: exit status 1",
            "Traceback (most recent call last)",
            "relay.py\", line",
            "ValueError: failing on purpose at frame 3",
            "error: frame 3 of stream 0: failing on purpose at frame 3",
        ],
    );
    assert_cleaned_up(&run.result, &run.out);
}

#[test]
fn a_wrong_schema_version_from_python_is_refused_by_the_rust_reader() {
    let graph = format!(
        "[[stage]]\nid = \"emit\"\nexec = {:?}\n\n\
         [[stage]]\nid = \"check\"\nexec = \"troupe-test-check\"\ninputs.frames = \"emit.frames\"\n",
        py_stage("bad_version.py"),
    );
    let run = run_graph(&graph, &[]);
    assert_failed(
        &run.result,
        &[
            "stage `check` failed: exit status 1",
            "wrong version of FRAM: expected version 2, got 9",
        ],
    );
}

#[test]
fn a_wrong_schema_version_from_rust_is_refused_by_the_python_reader() {
    // the same bad emitter, read by a Python stage: the Python reader's error, in the same words
    let graph = format!(
        "[[stage]]\nid = \"emit\"\nexec = {:?}\n\n\
         [[stage]]\nid = \"check\"\nexec = {:?}\ninputs.frames = \"emit.frames\"\n",
        py_stage("bad_version.py"),
        py_stage("check.py"),
    );
    let run = run_graph(&graph, &[]);
    assert_failed(
        &run.result,
        &[
            "stage `check` failed: exit status 1",
            "input `frames`: wrong version of FRAM: expected version 2, got 9",
        ],
    );
}

#[test]
fn troupe_check_names_a_missing_python_file_with_its_line() {
    let dir = temp();
    let graph = write_graph(
        dir.path(),
        "g.toml",
        "[[stage]]\nid = \"emit\"\nexec = \"troupe-test-emit\"\n\n\
         [[stage]]\nid = \"contact\"\nexec = \"stages/no_such_stage.py\"\ninputs.frames = \"emit.frames\"\n",
    );
    let r = run_troupe(&["check", graph.to_str().unwrap()]);
    assert!(!r.status.success(), "{}", r.stdout);
    let want = format!(
        "{}:7: stage `contact`: Python stage `stages/no_such_stage.py` not found",
        graph.display()
    );
    assert!(r.stderr.contains(&want), "no {want:?} in:\n{}", r.stderr);
}

/// Runs `source` (configured with `source_config`) -> preprocess -> both contact stages, the Rust
/// one and the Python one, into a Python stage that compares their Contacts byte for byte; returns
/// (frames, identical frames, pairs, pairs touching) and the differences.
fn compare_contact_stages(source_config: &str) -> (serde_json::Value, GraphRun) {
    let graph = format!(
        "[[stage]]\nid = \"source\"\nexec = \"troupe-source\"\nconfig = {{ {source_config} }}\n\n\
         [[stage]]\nid = \"preprocess\"\nexec = \"troupe-preprocess\"\ninputs.frames = \"source.frames\"\n\n\
         [[stage]]\nid = \"contact\"\nexec = \"troupe-contact\"\nconfig = {{ write_json = false }}\n\
         inputs.people = \"preprocess.people\"\ninputs.meshes = \"preprocess.meshes\"\n\n\
         [[stage]]\nid = \"contact_py\"\nexec = {:?}\n\
         inputs.people = \"preprocess.people\"\ninputs.meshes = \"preprocess.meshes\"\n\n\
         [[stage]]\nid = \"compare\"\nexec = {:?}\n\
         inputs.rust = \"contact.contacts\"\ninputs.python = \"contact_py.contacts\"\n",
        python_dir()
            .join("examples/contact_proximity.py")
            .to_string_lossy(),
        py_stage("compare_contacts.py"),
    );
    let run = run_graph_ok(&graph, &[]);
    let path = run.out.join("compare-compare.json");
    let text = std::fs::read_to_string(&path).expect("compare report");
    (serde_json::from_str(&text).expect("JSON"), run)
}

fn assert_identical(report: &serde_json::Value, frames: u64) {
    assert_eq!(report["frames"], frames, "{report}");
    assert_eq!(report["identical"], frames, "{report}");
}

#[test]
fn the_python_contact_stage_sends_the_rust_stages_contacts_on_the_bundled_photo() {
    let photo = repo_root().join("examples/basketball1.png");
    let (report, run) = compare_contact_stages(&format!(
        "paths = [{:?}], fov_deg = 60",
        photo.to_string_lossy()
    ));
    assert_identical(&report, 1);
    assert!(report["pairs"].as_u64() > Some(0), "{report}");
    // the Python stage writes the same per-frame JSON as the Rust one
    let json = run.out.join("contacts/frame_000000.json");
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("contacts JSON")).unwrap();
    assert_eq!(written["format"], "troupe-contacts/1");
}

/// `troupe synth --category close --count 4 --seed 5` into `dir`: the scenes' images, as TOML
/// strings for `troupe-source`'s `paths`.
fn close_scenes(dir: &std::path::Path) -> Vec<String> {
    let scenes = dir.join("close");
    let r = run_troupe(&[
        "synth",
        "--category",
        "close",
        "--count",
        "4",
        "--seed",
        "5",
        "--out",
        scenes.to_str().expect("UTF-8 path"),
    ]);
    assert!(r.status.success(), "{}", r.stderr);
    let mut images: Vec<String> = std::fs::read_dir(&scenes)
        .expect("synthetic scenes")
        .flatten()
        .map(|e| e.path().join("rgb.png"))
        .filter(|p| p.exists())
        .map(|p| format!("{:?}", p.to_string_lossy()))
        .collect();
    images.sort();
    assert_eq!(images.len(), 4, "{images:?}");
    images
}

#[test]
fn the_python_contact_stage_sends_the_rust_stages_contacts_on_synthetic_close_scenes() {
    let dir = temp();
    let images = close_scenes(dir.path());
    let (report, _run) = compare_contact_stages(&format!(
        "paths = [{}], intrinsics_file = \"scene.json\"",
        images.join(", ")
    ));
    assert_identical(&report, 4);
    // close scenes: people touch, so the comparison covers contacts found, not only empty ones
    assert!(report["touching"].as_u64() > Some(0), "{report}");
}

/// Runs `source` -> preprocess -> for each `(name, config)` of `variants` the Rust contact stage
/// (`contact_<name>`) and the Python one (`py_<name>`), both with `config`, compared byte for byte by
/// `same_<name>`; and the Rust stage with its defaults (`contact_default`) compared with each
/// variant's Rust stage by `vs_default_<name>`. Returns each variant's two reports, (Rust vs
/// Python, default vs variant).
fn compare_contact_variants(
    source_config: &str,
    variants: &[(&str, &str)],
) -> Vec<(serde_json::Value, serde_json::Value)> {
    let python = python_dir().join("examples/contact_proximity.py");
    let compare = py_stage("compare_contacts.py");
    let bodies = "inputs.people = \"preprocess.people\"\ninputs.meshes = \"preprocess.meshes\"\n";
    let mut graph = format!(
        "[[stage]]\nid = \"source\"\nexec = \"troupe-source\"\nconfig = {{ {source_config} }}\n\n\
         [[stage]]\nid = \"preprocess\"\nexec = \"troupe-preprocess\"\ninputs.frames = \"source.frames\"\n\n\
         [[stage]]\nid = \"contact_default\"\nexec = \"troupe-contact\"\nconfig = {{ write_json = false }}\n{bodies}\n"
    );
    for (name, config) in variants {
        graph += &format!(
            "[[stage]]\nid = \"contact_{name}\"\nexec = \"troupe-contact\"\n\
             config = {{ write_json = false, {config} }}\n{bodies}\n\
             [[stage]]\nid = \"py_{name}\"\nexec = {python:?}\n\
             config = {{ write_json = false, {config} }}\n{bodies}\n\
             [[stage]]\nid = \"same_{name}\"\nexec = {compare:?}\n\
             inputs.rust = \"contact_{name}.contacts\"\ninputs.python = \"py_{name}.contacts\"\n\n\
             [[stage]]\nid = \"vs_default_{name}\"\nexec = {compare:?}\n\
             inputs.rust = \"contact_default.contacts\"\ninputs.python = \"contact_{name}.contacts\"\n\n"
        );
    }
    let run = run_graph_ok(&graph, &[]);
    let read = |stage: &str| -> serde_json::Value {
        let path = run.out.join(format!("compare-{stage}.json"));
        let text = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("no compare report {}: {e}", path.display()));
        serde_json::from_str(&text).expect("JSON")
    };
    variants
        .iter()
        .map(|(name, _)| {
            (
                read(&format!("same_{name}")),
                read(&format!("vs_default_{name}")),
            )
        })
        .collect()
}

#[test]
fn the_python_contact_stage_sends_the_rust_stages_contacts_with_the_2d_adjacency_on() {
    // the part masks' adjacency is off by default (adjacency_weight 0, min_adjacent_pixels 0); on,
    // as the soft logit term (with a radius and saturation of its own) and as the hard gate
    let dir = temp();
    let images = close_scenes(dir.path());
    let variants = [
        (
            "weight",
            "adjacency_weight = 0.5, adjacency_px = 2, adjacency_pixels = 5.0",
        ),
        ("gate", "min_adjacent_pixels = 4"),
        (
            "both",
            "adjacency_weight = 2.0, min_adjacent_pixels = 1, adjacency_px = 4",
        ),
    ];
    let reports = compare_contact_variants(
        &format!(
            "paths = [{}], intrinsics_file = \"scene.json\"",
            images.join(", ")
        ),
        &variants,
    );
    for ((name, config), (same, vs_default)) in variants.iter().zip(&reports) {
        // Python and Rust agree, byte for byte, on every frame
        assert_identical(same, 4);
        assert!(same["touching"].as_u64() > Some(0), "{name}: {same}");
        // and the adjacency mattered: the contacts differ from the default's on some frame, so the
        // comparison above covered the adjacency path
        assert_eq!(vs_default["frames"], 4, "{name}: {vs_default}");
        assert!(
            vs_default["identical"].as_u64() < Some(4),
            "{name} ({config}): the contacts are the defaults' on every frame, so the adjacency \
             was not exercised: {vs_default}"
        );
    }
}

#[test]
fn a_python_stage_logs_into_the_runs_rerun_recording() {
    // the Python contact stage with `--rerun save`: its own file in <out>/rerun/, in the same
    // recording as the Rust stages' files, with its time per frame and what it logs itself; its
    // `contacts` output feeds nothing here (a message loaned there is dropped, as in Rust)
    let photo = repo_root().join("examples/basketball1.png");
    let graph = format!(
        "[[stage]]\nid = \"source\"\nexec = \"troupe-source\"\nconfig = {{ paths = [{:?}], fov_deg = 60 }}\n\n\
         [[stage]]\nid = \"preprocess\"\nexec = \"troupe-preprocess\"\ninputs.frames = \"source.frames\"\n\n\
         [[stage]]\nid = \"contact\"\nexec = {:?}\nconfig = {{ write_json = false }}\n\
         inputs.people = \"preprocess.people\"\ninputs.meshes = \"preprocess.meshes\"\n",
        photo.to_string_lossy(),
        python_dir()
            .join("examples/contact_proximity.py")
            .to_string_lossy(),
    );
    let run = run_graph_ok(&graph, &["--rerun", "save"]);
    let folder = run.out.join("rerun");
    let files: Vec<PathBuf> = ["preprocess.rrd", "contact.rrd"]
        .iter()
        .map(|f| folder.join(f))
        .collect();
    for f in &files {
        assert!(f.is_file(), "no {}", f.display());
    }
    let out = std::process::Command::new(repo_root().join(".venv/bin/python"))
        .arg(repo_root().join("tools/rrd_contents.py"))
        .args(&files)
        .env("XDG_CONFIG_HOME", run.dir.path().join("config"))
        .env("XDG_DATA_HOME", run.dir.path().join("data"))
        .output()
        .expect("run tools/rrd_contents.py");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let contents: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let files = contents.as_array().expect("a list of files");
    assert_eq!(files.len(), 2, "{contents}");
    let recording = |f: &serde_json::Value| -> (String, String) {
        let stores = f["stores"].as_array().expect("stores");
        assert_eq!(stores.len(), 1, "{f}");
        assert_eq!(stores[0]["kind"], "recording", "{f}");
        (
            stores[0]["application_id"].to_string(),
            stores[0]["recording_id"].to_string(),
        )
    };
    let (rust, python) = (&files[0], &files[1]);
    assert!(
        python["path"]
            .as_str()
            .is_some_and(|p| p.ends_with("contact.rrd")),
        "{python}"
    );
    assert_eq!(recording(python), recording(rust), "{contents}");
    assert_eq!(recording(python).0, "\"troupe\"", "{contents}");
    let entities: Vec<&str> = python["entities"]
        .as_array()
        .expect("entities")
        .iter()
        .filter_map(|e| e.as_str())
        .map(|e| e.trim_start_matches('/'))
        .collect();
    for want in ["timing/contact", "contact/log", "contact/signature/0_1"] {
        assert!(entities.contains(&want), "no {want} in {entities:?}");
    }
}

/// Starts emit (without end) -> the Python relay -> check, in `dir`; returns the launcher and the
/// run's output folder once relay and check run.
fn start_endless_python_run(dir: &std::path::Path) -> (std::process::Child, PathBuf) {
    let graph = format!(
        "[[stage]]\nid = \"emit\"\nexec = \"troupe-test-emit\"\nconfig = {{ count = 100000, delay_ms = 2 }}\n\n\
         [[stage]]\nid = \"relay\"\nexec = {:?}\ninputs.frames = \"emit.frames\"\n\n\
         [[stage]]\nid = \"check\"\nexec = \"troupe-test-check\"\ninputs.frames = \"relay.frames\"\n",
        py_stage("relay.py"),
    );
    let path = write_graph(dir, "g.toml", &graph);
    let out = dir.join("out");
    let child = spawn_graph_file(&path, &out, &[]);
    for stage in ["relay", "check"] {
        wait_for_pid(&out, stage, std::time::Duration::from_secs(30));
    }
    std::thread::sleep(std::time::Duration::from_millis(500));
    (child, out)
}

#[test]
fn sigint_to_the_launcher_stops_a_python_stage_cleanly() {
    let dir = temp();
    let (child, out) = start_endless_python_run(dir.path());
    let launcher = child.id() as i32;
    // SAFETY: kill(2) on the launcher we started.
    unsafe {
        libc::kill(launcher, libc::SIGINT);
    }
    let r = wait_with_watchdog(child, std::time::Duration::from_secs(60));
    assert_eq!(r.status.code(), Some(130), "{}", r.stderr);
    assert_logged(&r, &["interrupted"]);
    // a stop is no error: the Python stage stops without a traceback
    for blame in [
        "stage `relay` failed",
        "[relay] Traceback",
        "[relay] error:",
    ] {
        assert!(!r.stderr.contains(blame), "{blame:?} in:\n{}", r.stderr);
    }
    assert_cleaned_up(&r, &out);
}

#[test]
fn a_python_stage_whose_consumer_dies_is_not_blamed() {
    // the Rust stage the Python relay feeds is killed: the launcher names it, not the relay
    let dir = temp();
    let (child, out) = start_endless_python_run(dir.path());
    let check = wait_for_pid(&out, "check", std::time::Duration::from_secs(1));
    // SAFETY: kill(2) on a pid our run started.
    unsafe {
        libc::kill(check, libc::SIGKILL);
    }
    let r = wait_with_watchdog(child, std::time::Duration::from_secs(60));
    assert!(!r.status.success(), "{}", r.stderr);
    assert_logged(&r, &["stage `check` failed: killed by signal 9 (SIGKILL)"]);
    // a stop is no error: the Python stage stops without a traceback
    for blame in [
        "stage `relay` failed",
        "[relay] Traceback",
        "[relay] error:",
    ] {
        assert!(!r.stderr.contains(blame), "{blame:?} in:\n{}", r.stderr);
    }
    assert_cleaned_up(&r, &out);
}

#[test]
fn troupe_check_reads_a_python_stages_ports_and_config_keys_from_its_describe() {
    // `troupe check` runs `relay.py --describe`: its config defaults name the keys, its ports the types
    let dir = temp();
    let graph = |relay: &str| {
        format!(
            "[[stage]]\nid = \"emit\"\nexec = \"troupe-test-emit\"\n\n\
             [[stage]]\nid = \"relay\"\nexec = {:?}\n{relay}\n",
            py_stage("relay.py"),
        )
    };
    let ok = write_graph(
        dir.path(),
        "ok.toml",
        &graph("config = { fail_at = 3 }\ninputs.frames = \"emit.frames\""),
    );
    let r = run_troupe(&["check", ok.to_str().expect("UTF-8 path")]);
    assert!(r.status.success(), "{}", r.stderr);
    let typo = write_graph(
        dir.path(),
        "typo.toml",
        &graph("config = { fial_at = 3 }\ninputs.frames = \"emit.frames\""),
    );
    let r = run_troupe(&["check", typo.to_str().expect("UTF-8 path")]);
    assert!(!r.status.success(), "{}", r.stdout);
    let want = "stage `relay` has no config key `fial_at`; its keys are: fail_at";
    assert!(r.stderr.contains(want), "no {want:?} in:\n{}", r.stderr);
    // a port fed the wrong message type: relay's `people` input takes People
    let wrong = write_graph(
        dir.path(),
        "wrong.toml",
        &graph("inputs.frames = \"emit.frames\"\ninputs.people = \"emit.meshes\""),
    );
    let r = run_troupe(&["check", wrong.to_str().expect("UTF-8 path")]);
    assert!(!r.status.success(), "{}", r.stdout);
    let want = "stage `relay`, input `people` takes People messages but `emit.meshes` sends Meshes";
    assert!(r.stderr.contains(want), "no {want:?} in:\n{}", r.stderr);
}
