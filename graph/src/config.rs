//! Stage config as JSON: the one deep merge (a stage's defaults, then the graph file's table, then
//! `--set`), and the check of nested keys against the defaults a stage describes.
//!
//! Tables merge key by key at every depth, so `joint = { iterations = 30 }` keeps the stage's own
//! `joint.tolerance`; any other value (numbers, strings, arrays) replaces what was there.

use std::path::Path;

use serde_json::{Map, Value};

/// Merges `over` into `base`: objects key by key, recursively; anything else replaces.
pub fn merge(base: &mut Value, over: &Value) {
    match (base, over) {
        (Value::Object(b), Value::Object(o)) => {
            for (k, v) in o {
                match b.get_mut(k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (slot, v) => *slot = v.clone(),
    }
}

/// `defaults` with `given` merged in (what a stage runs with); `given` null (no config) keeps the
/// defaults.
pub fn merged(defaults: &Value, given: &Value) -> Value {
    let mut config = defaults.clone();
    if !given.is_null() {
        merge(&mut config, given);
    }
    config
}

/// Sets the value at `path` (`["weights", "contact"]`), creating the tables on the way; a value that
/// stands where a table is needed is replaced (the key check reports it).
pub fn set(config: &mut Map<String, Value>, path: &[String], value: Value) {
    let Some((last, parents)) = path.split_last() else {
        return;
    };
    let mut table = config;
    for key in parents {
        let slot = table
            .entry(key.clone())
            .or_insert_with(|| Value::Object(Map::new()));
        if !slot.is_object() {
            *slot = Value::Object(Map::new());
        }
        let Value::Object(next) = slot else {
            return;
        };
        table = next;
    }
    merge(table.entry(last.clone()).or_insert(Value::Null), &value);
}

/// Makes the relative file paths at `keys` (dotted, `"weights.file"`) of `config` absolute against
/// `base`: a string, or every string of a list; other values (`null`, absent keys) and URLs
/// (`rtsp://...`, which a source's `paths` may hold) stay.
pub fn resolve_paths(config: &mut Map<String, Value>, keys: &[String], base: &Path) {
    let absolute = |v: &mut Value| {
        if let Value::String(s) = v {
            if !s.is_empty() && !s.contains("://") && Path::new(s.as_str()).is_relative() {
                *s = base.join(s.as_str()).to_string_lossy().into_owned();
            }
        }
    };
    for key in keys {
        let mut parts = key.split('.');
        let first = parts.next().and_then(|k| config.get_mut(k));
        let slot = parts
            .try_fold(first, |v, k| Some(v?.as_object_mut()?.get_mut(k)))
            .flatten();
        match slot {
            Some(Value::Array(items)) => items.iter_mut().for_each(absolute),
            Some(v) => absolute(v),
            None => {}
        }
    }
}

/// A config key that the stage does not have, or a table where the stage has a value (or the
/// reverse).
#[derive(Debug, Clone, PartialEq)]
pub enum KeyProblem {
    /// `path` is not among the keys of its table; `known` are that table's keys.
    Unknown {
        path: Vec<String>,
        known: Vec<String>,
    },
    /// The stage's default at `path` is a table (with keys `known`) but a value was given.
    NotATable {
        path: Vec<String>,
        known: Vec<String>,
    },
    /// The stage's default at `path` is a value but a table was given.
    NotAValue { path: Vec<String> },
}

impl KeyProblem {
    pub fn path(&self) -> &[String] {
        match self {
            KeyProblem::Unknown { path, .. }
            | KeyProblem::NotATable { path, .. }
            | KeyProblem::NotAValue { path } => path,
        }
    }
}

/// Every key of `given` checked against `defaults`, at every depth. A default that is `null` (an
/// optional value) or an empty table (a map of free keys) accepts anything.
pub fn key_problems(given: &Map<String, Value>, defaults: &Map<String, Value>) -> Vec<KeyProblem> {
    let mut problems = Vec::new();
    walk(given, defaults, &mut Vec::new(), &mut problems);
    problems.sort_by(|a, b| a.path().cmp(b.path()));
    problems
}

fn sorted_keys(table: &Map<String, Value>) -> Vec<String> {
    let mut keys: Vec<String> = table.keys().cloned().collect();
    keys.sort();
    keys
}

fn walk(
    given: &Map<String, Value>,
    defaults: &Map<String, Value>,
    at: &mut Vec<String>,
    problems: &mut Vec<KeyProblem>,
) {
    for (key, value) in given {
        at.push(key.clone());
        match (defaults.get(key), value) {
            (None, _) => problems.push(KeyProblem::Unknown {
                path: at.clone(),
                known: sorted_keys(defaults),
            }),
            (Some(Value::Object(inner)), Value::Object(v)) if !inner.is_empty() => {
                walk(v, inner, at, problems)
            }
            (Some(Value::Object(inner)), v) if !inner.is_empty() && !v.is_object() => problems
                .push(KeyProblem::NotATable {
                    path: at.clone(),
                    known: sorted_keys(inner),
                }),
            (Some(d), Value::Object(_)) if !d.is_null() && !d.is_object() => {
                problems.push(KeyProblem::NotAValue { path: at.clone() })
            }
            _ => {}
        }
        at.pop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn refine_like() -> Value {
        json!({
            "joint": { "iterations": 60, "tolerance": 0.01, "max_damping": 1000.0 },
            "weights": { "contact": 500.0, "prior": 0.001 },
            "prior": "models/prior/pose_gmm.safetensors",
            "translation_body_model": null,
            "paths": ["a", "b"],
        })
    }

    #[test]
    fn a_partial_nested_table_keeps_the_other_defaults() {
        let config = merged(&refine_like(), &json!({ "joint": { "iterations": 30 } }));
        assert_eq!(
            config["joint"],
            json!({ "iterations": 30, "tolerance": 0.01, "max_damping": 1000.0 })
        );
        assert_eq!(config["weights"], refine_like()["weights"]);
    }

    #[test]
    fn values_and_arrays_replace() {
        let config = merged(&refine_like(), &json!({ "paths": ["c"], "prior": "p" }));
        assert_eq!(config["paths"], json!(["c"]));
        assert_eq!(config["prior"], json!("p"));
    }

    #[test]
    fn set_addresses_nested_keys() {
        let mut config = json!({ "weights": { "prior": 0.5 } })
            .as_object()
            .cloned()
            .unwrap();
        set(
            &mut config,
            &["weights".into(), "contact".into()],
            json!(800),
        );
        set(
            &mut config,
            &["joint".into(), "iterations".into()],
            json!(30),
        );
        assert_eq!(
            Value::Object(config),
            json!({ "weights": { "prior": 0.5, "contact": 800 }, "joint": { "iterations": 30 } })
        );
    }

    #[test]
    fn relative_paths_become_absolute_against_the_base() {
        let mut config = refine_like();
        config["joint"]["file"] = json!("j.bin");
        config["abs"] = json!("/data/x.png");
        config["paths"] = json!(["a", "b", "rtsp://cam/1"]);
        let keys: Vec<String> = [
            "prior",
            "translation_body_model",
            "paths",
            "joint.file",
            "abs",
            "missing.key",
        ]
        .map(String::from)
        .to_vec();
        resolve_paths(config.as_object_mut().unwrap(), &keys, Path::new("/home/t"));
        assert_eq!(
            config["prior"],
            json!("/home/t/models/prior/pose_gmm.safetensors")
        );
        assert_eq!(config["translation_body_model"], Value::Null);
        assert_eq!(
            config["paths"],
            json!(["/home/t/a", "/home/t/b", "rtsp://cam/1"])
        );
        assert_eq!(config["joint"]["file"], json!("/home/t/j.bin"));
        assert_eq!(config["abs"], json!("/data/x.png"));
        assert_eq!(config["joint"]["iterations"], json!(60));
    }

    #[test]
    fn nested_keys_are_checked() {
        let defaults = refine_like();
        let defaults = defaults.as_object().unwrap();
        let given = json!({
            "joint": { "iteratons": 30, "tolerance": 0.1 },
            "weights": 3,
            "prior": { "x": 1 },
            "translation_body_model": { "anything": 1 },
            "nope": 1,
        });
        let problems = key_problems(given.as_object().unwrap(), defaults);
        let path = |p: &[&str]| p.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(
            problems,
            vec![
                KeyProblem::Unknown {
                    path: path(&["joint", "iteratons"]),
                    known: path(&["iterations", "max_damping", "tolerance"]),
                },
                KeyProblem::Unknown {
                    path: path(&["nope"]),
                    known: path(&[
                        "joint",
                        "paths",
                        "prior",
                        "translation_body_model",
                        "weights"
                    ]),
                },
                KeyProblem::NotAValue {
                    path: path(&["prior"]),
                },
                KeyProblem::NotATable {
                    path: path(&["weights"]),
                    known: path(&["contact", "prior"]),
                },
            ]
        );
    }
}
