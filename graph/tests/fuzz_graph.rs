//! Fuzzing the graph-file checker that `troupe check` and `troupe run` call before they start any
//! stage: arbitrary bytes, arbitrary text, and text built from the pieces of graph files (stages,
//! inputs, nested config, `--set` overrides) must never panic and always answer with `GraphErrors`
//! or a checked graph. Executables are described by a stand-in, so nothing is run.
//!
//! `cargo test -p troupe-graph --test fuzz_graph` runs a few thousand inputs per target (set
//! `TROUPE_FUZZ_CASES` for more); the ignored tests run 1,000,000 per target:
//! `cargo test --release -p troupe-graph --test fuzz_graph -- --ignored --nocapture`.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use proptest::collection::vec;
use proptest::prelude::*;
use serde_json::json;
use troupe_graph::describe::{Describe, PortDescribe};
use troupe_graph::file::{check_graph_bytes, Override};

/// Inputs per target in the normal test run (CI), unless `TROUPE_FUZZ_CASES` says otherwise.
const CI_CASES: u32 = 2000;

fn port(name: &str, schema: &str, required: bool) -> PortDescribe {
    PortDescribe {
        name: name.into(),
        schema: schema.into(),
        required,
    }
}

/// Stand-in for `exec --describe`: three stages with flat and nested config, anything else missing.
fn describe(exec: &str, _graph_dir: &Path) -> Result<(PathBuf, Describe), String> {
    let (inputs, outputs, config) = match exec {
        "emit" => (
            vec![],
            vec![port("frames", "FRAM", false), port("meshes", "MESH", false)],
            json!({ "count": 3, "pattern": { "seed": 1, "step": 2 } }),
        ),
        "relay" => (
            vec![port("frames", "FRAM", true)],
            vec![port("frames", "FRAM", false)],
            json!({ "delay_ms": 0, "free": {}, "maybe": null }),
        ),
        "sink" => (
            vec![port("frames", "FRAM", true), port("meshes", "MESH", false)],
            vec![],
            json!({ "weights": { "contact": 500.0, "prior": { "a": 1, "b": [1, 2] } }, "paths": [] }),
        ),
        _ => return Err(format!("executable `{exec}` not found")),
    };
    Ok((
        PathBuf::from(exec),
        Describe {
            stage: exec.into(),
            about: "fuzz stand-in".into(),
            inputs,
            outputs,
            config,
            paths: vec!["paths".into()],
        },
    ))
}

/// How the checker answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Answer {
    /// Every check passed.
    Checked,
    /// Parsed, then refused by the checks of stages, inputs or config.
    RefusedByChecks,
    /// Refused while reading the text.
    RefusedAsText,
}

fn check(bytes: &[u8], overrides: &[Override]) -> Answer {
    match check_graph_bytes(Path::new("fuzz.toml"), bytes, overrides, &mut describe) {
        Ok(graph) => {
            // a checked graph is complete: every stage described, every input resolved
            for s in &graph.stages {
                for i in &s.inputs {
                    assert!(graph.stages.iter().any(|t| t.id == i.from_stage));
                }
            }
            Answer::Checked
        }
        Err(errors) => {
            assert!(!errors.0.is_empty());
            assert!(!errors.to_string().is_empty());
            let by_checks = errors
                .0
                .iter()
                .any(|e| e.message.contains("stage") || e.message.contains("--set"));
            if by_checks {
                Answer::RefusedByChecks
            } else {
                Answer::RefusedAsText
            }
        }
    }
}

/// A graph file as pieces of what graph files hold, plus junk, in any order.
fn graph_text() -> impl Strategy<Value = String> {
    // mostly valid names, so that whole graphs pass now and then
    let ident = prop_oneof![
        6 => prop::sample::select(vec!["emit", "relay", "sink", "a", "b"]),
        1 => prop::sample::select(vec!["", "bad id", "émit", "x.y"]),
    ];
    let exec = prop_oneof![
        6 => prop::sample::select(vec!["emit", "relay", "sink"]),
        1 => prop::sample::select(vec!["nope", "", "./emit"]),
    ];
    let port = prop::sample::select(vec!["frames", "meshes", "people", ""]);
    let key = prop::sample::select(vec![
        "count",
        "pattern",
        "seed",
        "step",
        "delay_ms",
        "free",
        "maybe",
        "weights",
        "contact",
        "prior",
        "a",
        "b",
        "paths",
        "cuont",
        "\"quoted.key\"",
        "x",
    ]);
    let value = prop_oneof![
        Just("1".to_string()),
        Just("-9223372036854775808".to_string()),
        Just("1e400".to_string()),
        Just("nan".to_string()),
        Just("\"s\"".to_string()),
        Just("true".to_string()),
        Just("[]".to_string()),
        Just("[1, \"x\", { a = 1 }]".to_string()),
        Just("{}".to_string()),
        Just("1979-05-27T07:32:00Z".to_string()),
        any::<i64>().prop_map(|i| i.to_string()),
    ];
    let leaf = (key.clone(), value).prop_map(|(k, v)| format!("{k} = {v}"));
    let table = leaf.prop_recursive(3, 12, 4, move |inner| {
        (key.clone(), vec(inner, 0..4))
            .prop_map(|(k, entries)| format!("{k} = {{ {} }}", entries.join(", ")))
    });
    // an input per port at most (a repeated key is only a TOML error)
    let (input_ident, input_port) = (ident.clone(), port.clone());
    let input = move |p: &'static str| {
        let (ident, port) = (input_ident.clone(), input_port.clone());
        prop_oneof![
            3 => (ident.clone(), port.clone())
                .prop_map(move |(s, o)| format!("inputs.{p} = \"{s}.{o}\"")),
            1 => (ident.clone(), port.clone(), "[a-z]{0,7}", any::<i64>()).prop_map(
                move |(s, o, policy, depth)| format!(
                    "inputs.{p} = {{ from = \"{s}.{o}\", policy = \"{policy}\", depth = {} }}",
                    depth % 70
                )
            ),
        ]
    };
    let inputs = prop::sample::subsequence(vec!["frames", "meshes", "people"], 0..=3)
        .prop_flat_map(move |ports| ports.into_iter().map(&input).collect::<Vec<_>>());
    let config = prop_oneof![
        2 => vec(table.clone(), 0..4).prop_map(|t| format!("config = {{ {} }}", t.join(", "))),
        1 => vec(table.clone(), 0..3).prop_map(|t| format!("[stage.config]\n{}", t.join("\n"))),
    ];
    let stage = (
        ident.clone(),
        exec,
        inputs,
        prop::option::weighted(0.5, config),
    )
        .prop_map(|(id, exec, inputs, config)| {
            let mut block = format!("[[stage]]\nid = \"{id}\"\nexec = \"{exec}\"\n");
            for i in inputs {
                block.push_str(&i);
                block.push('\n');
            }
            if let Some(c) = config {
                block.push_str(&c);
                block.push('\n');
            }
            block
        });
    let junk = prop_oneof![
        Just("[[stage]]".to_string()),
        ident.prop_map(|i| format!("id = \"{i}\"")),
        Just("[stage.config.weights]".to_string()),
        table,
        "name = \"[^\"\\\\]{0,8}\"",
        ".{0,16}",
    ];
    (
        vec(stage, 0..4),
        prop::option::weighted(0.3, vec((any::<prop::sample::Index>(), junk), 1..3)),
    )
        .prop_map(|(stages, junk)| {
            let mut lines: Vec<String> = stages;
            for (at, line) in junk.into_iter().flatten() {
                let at = at.index(lines.len() + 1);
                lines.insert(at, line);
            }
            lines.join("\n")
        })
}

/// `--set` arguments, mostly of the right shape.
fn overrides() -> impl Strategy<Value = Vec<Override>> {
    prop::collection::vec(
        prop_oneof![
            "(emit|relay|sink|nobody)\\.(count|pattern\\.seed|weights\\.contact|weights\\.prior\\.a|free\\.z|maybe\\.q|cuont|weights\\.contcat|delay_ms\\.x)=(1|\"x\"|\\[1\\]|\\{a=1\\}|true|x y)",
            ".{0,12}",
        ],
        0..=1,
    )
    .prop_map(|args| args.iter().filter_map(|a| a.parse().ok()).collect())
}

troupe_tests::fuzz_runner!();

fn fuzz_bytes(cases: u32) {
    fuzz("graph, bytes", vec(any::<u8>(), 0..256), cases, |bytes| {
        check(&bytes, &[]);
    });
}

fn fuzz_text(cases: u32) {
    fuzz("graph, text", ".{0,128}", cases, |text: String| {
        check(text.as_bytes(), &[]);
    });
}

fn fuzz_graphs(cases: u32) {
    let answers: [AtomicU64; 3] = Default::default();
    let count = |a: Answer| answers[a as usize].fetch_add(1, Ordering::Relaxed);
    fuzz(
        "graph, graph-shaped text and --set",
        (graph_text(), overrides(), any::<u16>(), any::<u8>()),
        cases,
        |(text, sets, at, byte)| {
            count(check(text.as_bytes(), &sets));
            // and the same text with one byte changed (broken strings, UTF-8, brackets)
            let mut bytes = text.into_bytes();
            if !bytes.is_empty() {
                let at = at as usize % bytes.len();
                bytes[at] = byte;
            }
            check(&bytes, &sets);
        },
    );
    let [checked, refused, unread] = answers.map(|a| a.into_inner());
    eprintln!(
        "fuzz graph: of the unchanged texts {checked} passed every check, {refused} were refused by the checks, {unread} as text"
    );
    assert!(
        checked > 0 && refused > 0,
        "the generated graphs must reach the checks beyond parsing: {checked} passed, {refused} refused by the checks"
    );
}

troupe_tests::fuzz_tests!(
    fuzz_bytes,
    CI_CASES,
    checker_survives_arbitrary_bytes,
    checker_survives_a_million_arbitrary_byte_strings
);
troupe_tests::fuzz_tests!(
    fuzz_text,
    CI_CASES,
    checker_survives_arbitrary_text,
    checker_survives_a_million_arbitrary_texts
);
troupe_tests::fuzz_tests!(
    fuzz_graphs,
    CI_CASES,
    checker_survives_graph_shaped_text_and_overrides,
    checker_survives_a_million_graph_shaped_texts
);

#[test]
fn the_graph_generator_reaches_checked_graphs() {
    // the pieces must be able to make a graph that passes, or the fuzzing never gets past parsing
    let text = "[[stage]]\nid = \"emit\"\nexec = \"emit\"\nconfig = { pattern = { seed = 3 } }\n[[stage]]\nid = \"sink\"\nexec = \"sink\"\ninputs.frames = \"emit.frames\"\n";
    let sets: Vec<Override> = vec!["sink.weights.prior.a=2".parse().unwrap()];
    let graph =
        check_graph_bytes(Path::new("g.toml"), text.as_bytes(), &sets, &mut describe).unwrap();
    assert_eq!(
        graph.stages[0].config["pattern"],
        json!({ "seed": 3, "step": 2 })
    );
    assert_eq!(
        graph.stages[1].config["weights"]["prior"],
        json!({ "a": 2, "b": [1, 2] })
    );
    let not_utf8 = check_graph_bytes(
        Path::new("g.toml"),
        b"name = \"a\"\n\xff",
        &[],
        &mut describe,
    )
    .unwrap_err();
    assert_eq!(not_utf8.0[0].line, Some(2));
}
