//! `troupe check`: each class of graph error names the file, the line and what to write instead.

#![allow(clippy::unwrap_used)] // test helpers: a failed unwrap fails the test

mod common;

use common::*;

/// Checks `graph` and returns the error output; asserts exit status 2.
fn check_fails(graph: &str, extra: &[&str]) -> (String, String) {
    let dir = temp();
    let path = write_graph(dir.path(), "bad.toml", graph);
    let mut args = vec!["check", path.to_str().unwrap()];
    args.extend_from_slice(extra);
    let r = run_troupe(&args);
    assert_eq!(
        r.status.code(),
        Some(2),
        "expected a graph error, got:\n{}{}",
        r.stdout,
        r.stderr
    );
    (r.stderr, path.display().to_string())
}

/// Asserts that checking `graph` fails with `message` on line `line` of its file; returns the whole
/// error output.
fn refused_on(graph: &str, line: u32, message: &str) -> String {
    let (err, file) = check_fails(graph, &[]);
    assert!(err.contains(&format!("{file}:{line}: {message}")), "{err}");
    err
}

/// Asserts that checking `graph` with `extra` arguments fails saying `message` (on no particular
/// line).
fn refused_with(graph: &str, extra: &[&str], message: &str) {
    let (err, _) = check_fails(graph, extra);
    assert!(err.contains(message), "{err}");
}

const SOURCE: &str = r#"
[[stage]]
id = "emit"
exec = "troupe-test-emit"
"#;

/// [`SOURCE`] and a stage `check` (`troupe-test-check`, lines 6 to 8) with `lines` after it.
fn with_check(lines: &str) -> String {
    format!("{SOURCE}\n[[stage]]\nid = \"check\"\nexec = \"troupe-test-check\"\n{lines}")
}

/// Checks `graph` and asserts that it passes; returns the finished check.
fn check_passes(graph: &str) -> Finished {
    let dir = temp();
    let path = write_graph(dir.path(), "good.toml", graph);
    let r = run_troupe(&["check", path.to_str().unwrap()]);
    assert!(r.status.success(), "{}\n{graph}", r.stderr);
    r
}

#[test]
fn a_good_graph_passes() {
    let r = check_passes(&with_check("inputs.frames = \"emit.frames\"\n"));
    assert!(
        r.stdout.contains("ok, 2 stages: emit -> check"),
        "{}",
        r.stdout
    );
}

#[test]
fn the_shipped_graphs_pass() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../graph/graphs");
    let mut graphs: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .map(|p| format!("graph/graphs/{}", p.file_name().unwrap().to_string_lossy()))
        .collect();
    graphs.sort();
    assert!(
        graphs.iter().any(|g| g.ends_with("image.toml")),
        "{graphs:?}"
    );
    for g in &graphs {
        let r = run_troupe(&["check", g]);
        assert!(r.status.success(), "{g}: {}", r.stderr);
    }
}

#[test]
fn unknown_executable() {
    let err = refused_on(
        "[[stage]]\nid = \"a\"\nexec = \"no-such-stage\"\n",
        3,
        "stage `a`: executable `no-such-stage` not found",
    );
    assert!(err.contains("write the name of a stage binary"), "{err}");
}

#[test]
fn unknown_stage_in_an_input() {
    refused_on(
        &with_check("inputs.frames = \"nobody.frames\"\n"),
        9,
        "stage `check`, input `frames`: no stage `nobody`; stages are: check, emit",
    );
}

#[test]
fn unknown_output() {
    refused_on(
        &with_check("inputs.frames = \"emit.images\"\n"),
        9,
        "stage `check`, input `frames`: stage `emit` has no output `images`; its outputs are: frames (Frame)",
    );
}

#[test]
fn unknown_input() {
    refused_on(
        &with_check("inputs.frames = \"emit.frames\"\ninputs.pictures = \"emit.frames\"\n"),
        10,
        "stage `check` (troupe-test-check) has no input `pictures`; its inputs are: frames (Frame)",
    );
}

#[test]
fn type_mismatch_between_output_and_input() {
    refused_on(
        &with_check("inputs.frames = \"emit.meshes\"\n"),
        9,
        "stage `check`, input `frames` takes Frame messages but `emit.meshes` sends Meshes; connect an output of type Frame such as `emit.frames`",
    );
}

#[test]
fn missing_required_input() {
    refused_on(
        &with_check(""),
        7,
        "stage `check` needs input `frames` (Frame); add `inputs.frames = \"<stage>.<output>\"`",
    );
}

#[test]
fn cycle() {
    let g = r#"
[[stage]]
id = "emit"
exec = "troupe-test-emit"

[[stage]]
id = "a"
exec = "troupe-test-relay"
inputs.frames = "b.frames"

[[stage]]
id = "b"
exec = "troupe-test-relay"
inputs.frames = "a.frames"
"#;
    let err = refused_on(g, 7, "the stages form a cycle: a -> b -> a");
    assert!(err.contains("remove one of these inputs"), "{err}");
}

#[test]
fn duplicate_id() {
    refused_on(
        &format!("{SOURCE}\n[[stage]]\nid = \"emit\"\nexec = \"troupe-test-emit\"\n"),
        7,
        "duplicate stage id `emit` (first used on line 3); give every stage its own id",
    );
}

#[test]
fn bad_queue_policy_and_depth() {
    refused_on(
        &with_check("inputs.frames = { from = \"emit.frames\", policy = \"newest\" }\n"),
        9,
        "stage `check`, input `frames`: unknown queue policy `newest`; write `policy = \"all\"`",
    );
    refused_on(
        &with_check("inputs.frames = { from = \"emit.frames\", depth = 0 }\n"),
        9,
        "stage `check`, input `frames`: queue depth 0 is out of range; write a depth from 1 to 64",
    );
}

#[test]
fn unknown_config_key_from_the_file_and_from_set() {
    refused_on(
        "[[stage]]\nid = \"emit\"\nexec = \"troupe-test-emit\"\nconfig = { cuont = 3 }\n",
        4,
        "stage `emit` has no config key `cuont`; its keys are: count, delay_ms, height, width",
    );

    refused_with(
        SOURCE,
        &["--set", "emit.speed=3"],
        "stage `emit` has no config key `speed`",
    );
    refused_with(
        SOURCE,
        &["--set", "nobody.count=3"],
        "`--set nobody.count`: no stage `nobody`; stages are: emit",
    );
}

#[test]
fn set_reaches_nested_config_keys_of_the_shipped_graph() {
    let r = run_troupe(&[
        "check",
        "graph/graphs/image.toml",
        "--set",
        "refine.weights.contact=800",
        "--set",
        "refine.joint.iterations=30",
    ]);
    assert!(r.status.success(), "{}", r.stderr);

    let r = run_troupe(&[
        "check",
        "graph/graphs/image.toml",
        "--set",
        "refine.weights.contcat=800",
    ]);
    assert_eq!(r.status.code(), Some(2), "{}{}", r.stdout, r.stderr);
    assert_logged(&r, &["`--set refine.weights.contcat`: stage `refine` has no config key `weights.contcat`; the keys of `weights` are: contact,"]);
}

#[test]
fn a_misspelt_nested_config_key_is_refused_on_its_line() {
    let g = format!(
        "{SOURCE}\n[[stage]]\nid = \"stubborn\"\nexec = \"troupe-test-stubborn\"\ninputs.frames = \"emit.frames\"\n\n[stage.config.ignore]\nfor_s = 1\nsigtrem = false\n"
    );
    refused_on(
        &g,
        13,
        "stage `stubborn` has no config key `ignore.sigtrem`; the keys of `ignore` are: for_s, sigterm",
    );
    refused_with(
        &format!("{SOURCE}\n[[stage]]\nid = \"stubborn\"\nexec = \"troupe-test-stubborn\"\ninputs.frames = \"emit.frames\"\nconfig = {{ ignore = 3 }}\n"),
        &[],
        "stage `stubborn`: config key `ignore` is a table; write `ignore = { key = value }` with keys from: for_s, sigterm",
    );
}

#[test]
fn set_overrides_a_config_value() {
    let run = run_graph_ok(
        &format!("{SOURCE}config = {{ count = 50 }}\n\n[[stage]]\nid = \"check\"\nexec = \"troupe-test-check\"\ninputs.frames = \"emit.frames\"\n"),
        &["--set", "emit.count=7"],
    );
    assert_eq!(read_report(&run.out, "check").frames.len(), 7);
}

#[test]
fn malformed_toml_and_unknown_keys() {
    let (err, file) = check_fails("[[stage]]\nid = \"a\"\nexec = \n", &[]);
    assert!(err.contains(&format!("{file}:3:")), "{err}");

    let (err, file) = check_fails(
        "[[stage]]\nid = \"a\"\nexec = \"troupe-test-emit\"\nimput = {}\n",
        &[],
    );
    assert!(
        err.contains(&format!("{file}:4:")) && err.contains("unknown field `imput`"),
        "{err}"
    );
    assert!(
        err.contains("`[[stage]]` tables with `id`, `exec`, `config`, `inputs` and `host`"),
        "{err}"
    );
}

#[test]
fn troupe_runs_extension_commands_such_as_synth() {
    let dir = temp();
    let out = dir.path().join("synth");
    let r = run_troupe(&[
        "synth",
        "--category",
        "single",
        "--count",
        "1",
        "--seed",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(r.status.success(), "{}", r.stderr);
    assert!(out.join("single_00000/scene.json").exists());
    let r = run_troupe(&["no-such-command"]);
    assert_eq!(r.status.code(), Some(2));
    assert_logged(&r, &["unknown command `no-such-command`"]);
}

#[test]
fn the_pipelines_the_stage_tests_build_check_and_are_wired_by_what_each_stage_makes() {
    let source = r#"paths = ["examples/basketball1.png"], fov_deg = 60"#;
    let measured = pipeline(
        "measured",
        source,
        &["preprocess", "contact", "refine", "export"].map(stage),
    );
    let truth = pipeline(
        "truth",
        source,
        &[
            stage("oracle").config("seed = 5"),
            stage("refine"),
            stage("initial").exec("troupe-export"),
        ],
    );
    for (text, wires) in [
        (
            &measured,
            [
                "id = \"contact\"\nexec = \"troupe-contact\"\ninputs.frames = \"source.frames\"\ninputs.people = \"preprocess.people\"\ninputs.meshes = \"preprocess.meshes\"\n",
                "id = \"refine\"\nexec = \"troupe-refine\"\ninputs.people = \"preprocess.people\"\ninputs.contacts = \"contact.contacts\"\n",
                "id = \"export\"\nexec = \"troupe-export\"\ninputs.frames = \"source.frames\"\ninputs.people = \"refine.people\"\ninputs.meshes = \"refine.meshes\"\n",
            ],
        ),
        (
            &truth,
            [
                "id = \"oracle\"\nexec = \"troupe-oracle\"\ninputs.frames = \"source.frames\"\nconfig = { seed = 5 }\n",
                "inputs.people = \"oracle.people\"\ninputs.contacts = \"oracle.contacts\"\n",
                "id = \"initial\"\nexec = \"troupe-export\"\ninputs.frames = \"source.frames\"\ninputs.people = \"refine.people\"\n",
            ],
        ),
    ] {
        for wire in wires {
            assert!(text.contains(wire), "{wire}\nnot in\n{text}");
        }
        check_passes(text);
    }
}

#[test]
#[should_panic(expected = "pipeline: no stage before `refine` makes contacts")]
fn a_pipeline_stage_with_nothing_to_take_from_is_refused() {
    pipeline("x", "", &[stage("preprocess"), stage("refine")]);
}

#[test]
fn hosts_are_checked_as_stages_are() {
    // a stage on a host the file does not name: the hosts it does name
    let graph = format!(
        "[hosts]\ngpu = {{ address = \"tcp/192.168.1.20:7447\" }}\n{}",
        with_check("host = \"gpx\"\ninputs.frames = \"emit.frames\"\n")
    );
    refused_on(&graph, 11, "stage `check`: no host `gpx`; hosts are: gpu");
    // no [hosts] at all: how to write one
    refused_on(
        &with_check("host = \"gpu\"\ninputs.frames = \"emit.frames\"\n"),
        9,
        "stage `check`: no host `gpu`; the file has no `[hosts]` table; add one",
    );
    // an address that is not a Zenoh TCP endpoint, a host name that cannot be one
    let bad = |hosts: &str| format!("[hosts]\n{hosts}\n{SOURCE}");
    refused_on(
        &bad("gpu = { address = \"192.168.1.20\" }"),
        2,
        "host `gpu`: `192.168.1.20` is not a Zenoh TCP endpoint; write `tcp/<address>:<port>`",
    );
    refused_on(
        &bad("gpu = { address = \"tcp/192.168.1.20:0\" }"),
        2,
        "host `gpu`: `tcp/192.168.1.20:0` is not a Zenoh TCP endpoint",
    );
    refused_on(
        &bad("GPU = { address = \"tcp/192.168.1.20:7447\" }"),
        2,
        "host name `GPU` may only hold lower-case letters, digits, `_` and `-`",
    );
    refused_on(
        &bad("gpu = { adress = \"tcp/192.168.1.20:7447\" }"),
        2,
        "unknown field `adress`",
    );
    // a good one passes, and so does the shipped two-host graph (`the_shipped_graphs_pass`)
    check_passes(&format!(
        "[hosts]\ngpu = {{ address = \"tcp/192.168.1.20:7447\" }}\n{}",
        with_check("host = \"gpu\"\ninputs.frames = \"emit.frames\"\n")
    ));
}
