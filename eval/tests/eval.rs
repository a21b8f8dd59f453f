//! `troupe eval` as a user runs it (real processes): ground truth fed back through the oracle graph
//! must score perfectly; noise must show; broken graphs and empty data sets give clear errors.

use std::path::Path;
use std::process::{Command, Output};

use std::time::Duration;
use troupe_synth::output::write_scene;
use troupe_synth::scene::{Category, Generator, SynthOptions};

use troupe_tests::process::{
    alive, all_pids, binary, leftovers, pipeline, repo_root as root, run_id_in, spawn_troupe,
    stage, wait_for_pid, wait_with_watchdog,
};

fn eval(args: &[&str]) -> Output {
    for b in ["troupe", "troupe-source", "troupe-oracle", "troupe-export"] {
        binary(b);
    }
    Command::new(binary("troupe-eval"))
        .args(args)
        .current_dir(root())
        .output()
        .expect("start troupe-eval")
}

fn text(o: &Output) -> String {
    format!(
        "status {}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// `count` scenes of every category at `size` pixels.
fn dataset(dir: &Path, count: u64, size: u32) {
    dataset_of(dir, &Category::ALL, count, size);
}

/// Scenes `0..count` of seed 21 of each of `categories` at `size` pixels, each in its folder
/// `<category>_<index>` of `dir`.
fn dataset_of(dir: &Path, categories: &[Category], count: u64, size: u32) {
    let g = Generator::load(
        &root().join("models/body/anny_notoes.safetensors"),
        &root().join("assets/makehuman"),
    )
    .expect("load the generator");
    let options = SynthOptions {
        width: size,
        height: size,
    };
    for &c in categories {
        for i in 0..count {
            let scene = g.generate(c, 21, i, &options).expect("generate");
            write_scene(&g, &scene, &dir.join(format!("{}_{i:05}", c.name())), 21, i)
                .expect("write");
        }
    }
}

/// `troupe eval` of the shipped oracle graph on `data` into `out`, plus `extra` arguments.
fn eval_oracle(data: &Path, out: &Path, extra: &[&str]) -> Output {
    let (data, out) = (
        data.to_str().expect("UTF-8 path"),
        out.to_str().expect("UTF-8 path"),
    );
    let mut args = vec![
        "--graph",
        "graph/graphs/oracle.toml",
        "--dataset",
        data,
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    eval(&args)
}

/// Like [`eval_oracle`], and asserts that it succeeded; returns its `eval.json`.
fn eval_oracle_ok(data: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let o = eval_oracle(data, out, extra);
    assert!(o.status.success(), "{}", text(&o));
    report(out)
}

/// The stderr of `o`, after asserting that it failed.
fn failed(o: Output) -> String {
    assert!(!o.status.success(), "{}", text(&o));
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The summary of all categories of the first export of `report`.
fn all_summary(report: &serde_json::Value) -> &serde_json::Value {
    report["graphs"][0]["exports"][0]["summaries"]
        .as_array()
        .and_then(|rows| rows.last())
        .unwrap_or_else(|| panic!("no summaries in {report}"))
}

/// A temporary folder holding `data/`: `count` scenes of every category at 128 pixels.
fn temp_dataset(count: u64) -> (tempfile::TempDir, std::path::PathBuf) {
    let tmp = tempfile::tempdir().expect("temp dir");
    let data = tmp.path().join("data");
    dataset(&data, count, 128);
    (tmp, data)
}

fn report(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("eval.json")).expect("eval.json");
    serde_json::from_str(&text).expect("eval.json is JSON")
}

fn f(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

#[test]
fn ground_truth_fed_back_scores_perfectly() {
    let (tmp, data) = temp_dataset(10);
    let out = tmp.path().join("eval");
    let o = eval_oracle(&data, &out, &[]);
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    for c in ["single", "occluded", "interacting", "close", "three", "all"] {
        assert!(stdout.contains(c), "{stdout}");
    }
    let r = report(&out);
    let exports = r["graphs"][0]["exports"].as_array().unwrap();
    assert_eq!(exports.len(), 1);
    assert_eq!(exports[0]["export"], "export");
    let rows = exports[0]["summaries"].as_array().unwrap();
    assert_eq!(rows.len(), 6, "five categories and all");
    for s in rows {
        let cat = s["category"].as_str().unwrap();
        let people = s["truth_people"].as_u64().unwrap();
        let scenes = s["scenes"].as_u64().unwrap();
        assert_eq!(scenes, if cat == "all" { 50 } else { 10 });
        assert_eq!(s["matched"].as_u64().unwrap(), people, "{cat}");
        assert_eq!(s["missed"], 0, "{cat}");
        assert_eq!(s["extra"], 0, "{cat}");
        // The same bodies: only float32 rounding of the vertices remains.
        assert!(f(s, "chamfer_cm") < 1e-3, "{cat}: {s}");
        assert!(f(s, "p2s_cm") < 1e-3, "{cat}: {s}");
        assert!(f(s, "chamfer_root_aligned_cm") < 1e-3, "{cat}: {s}");
        assert!(f(s, "root_error_cm") < 1e-3, "{cat}: {s}");
        // The same joints: the exported keypoints are the truth's, aligned or not.
        assert!(f(s, "mpjpe_cm") < 1e-3, "{cat}: {s}");
        assert!(f(s, "pa_mpjpe_cm") < 1e-3, "{cat}: {s}");
        if matches!(cat, "interacting" | "close" | "three" | "all") {
            assert_eq!(f(s, "depth_order_pct"), 100.0, "{cat}");
            assert!(f(s, "pair_distance_error_pct") < 1e-3, "{cat}: {s}");
            assert!(s["pair_distance_pairs"].as_u64().unwrap() >= 10, "{cat}");
            assert!(s["depth_order_pairs"].as_u64().unwrap() >= 10, "{cat}");
            // Penetration of the prediction is the truth's.
            let (p, t) = (f(s, "penetration_pct"), f(s, "truth_penetration_pct"));
            assert!((p - t).abs() < 0.01, "{cat}: {p} vs {t}");
            assert!(f(s, "penetration_max_cm") <= f(s, "truth_penetration_max_cm") + 0.01);
            // Contacts, geometric (from the meshes) and exported (the oracle's Contacts).
            for key in ["contacts_geometric", "contacts_predicted"] {
                let c = &s[key];
                assert_eq!(c["false_contacts"], 0, "{cat} {key}");
                if c["pairs_in_contact"].as_u64().unwrap() > 0 {
                    assert_eq!(c["found_contacts"], c["pairs_in_contact"], "{cat} {key}");
                    assert_eq!(f(c, "contact_f1"), 1.0, "{cat} {key}: {c}");
                    assert_eq!(f(&c["signature"], "iou"), 1.0, "{cat} {key}: {c}");
                    assert_eq!(f(&c["segmentation"], "iou"), 1.0, "{cat} {key}: {c}");
                    assert_eq!(f(&c["signature"], "f1"), 1.0, "{cat} {key}: {c}");
                }
            }
        } else {
            assert!(
                s["depth_order_pct"].is_null(),
                "{cat}: one person has no order"
            );
            assert!(s["pair_distance_error_pct"].is_null(), "{cat}: no pairs");
        }
        if cat == "close" {
            assert_eq!(
                s["contacts_geometric"]["pairs_in_contact"], 10,
                "every close scene touches"
            );
        }
    }
    // The CSV has the header and a row per category and all.
    let csv = std::fs::read_to_string(out.join("eval.csv")).unwrap();
    assert_eq!(csv.lines().count(), 7, "{csv}");
    // every line has as many fields as the header (no header or cell holds a comma)
    let fields: Vec<usize> = csv.lines().map(|l| l.split(',').count()).collect();
    assert!(fields.iter().all(|&n| n == fields[0]), "{fields:?}\n{csv}");
    assert!(
        csv.starts_with("graph,export,category,scenes,people"),
        "{csv}"
    );
    assert!(
        csv.lines()
            .next()
            .unwrap()
            .ends_with("MPJPE cm,PA-MPJPE cm,pair dist err %"),
        "{csv}"
    );
    // One graph gets the picture too, and no side-by-side table (nothing beside it).
    assert_eq!(picture(&out.join("compare.png")).0, 1400);
    assert!(!stdout.contains("side by side"), "{stdout}");
    // Every exported person's 17 keypoints come with their projections by the frame's camera.
    let frames = out.join("run/exports/export");
    let mut people = 0;
    // the frames' folders (tracks.json and animation.glb of the stream lie beside them)
    for d in std::fs::read_dir(&frames).unwrap() {
        let dir = d.unwrap().path();
        if !dir.is_dir() {
            continue;
        }
        let file = dir.join("scene.json");
        let scene: troupe_schemas::SceneFile =
            serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
        assert_eq!(scene.keypoint_names.len(), 17, "{}", file.display());
        assert_eq!(scene.keypoint_names[0], "nose");
        assert!(scene.body_coordinate_frame.unwrap().contains("OpenCV"));
        for p in &scene.people {
            let body = p.body.as_ref().expect("the oracle graph exports bodies");
            assert_eq!(body.keypoints_3d_opencv_m.len(), 17);
            assert_eq!(body.keypoints_2d_px.len(), 17);
            for (k3, k2) in body.keypoints_3d_opencv_m.iter().zip(&body.keypoints_2d_px) {
                let c = &scene.camera;
                let k2 = k2.expect("people in front of the camera");
                let u = c.fx * k3[0] / k3[2] + c.cx;
                let v = c.fy * k3[1] / k3[2] + c.cy;
                assert!((k2[0] - u).abs() < 1e-3 && (k2[1] - v).abs() < 1e-3);
            }
            people += 1;
        }
    }
    let all = rows.last().unwrap();
    assert_eq!(
        people,
        all["truth_people"].as_u64().unwrap(),
        "every person"
    );
}

#[test]
fn clothed_meshes_and_pose_noise() {
    let (tmp, data) = temp_dataset(1);
    // Clothed ground truth fed back is compared with the clothed truth.
    let out = tmp.path().join("clothed");
    let r = eval_oracle_ok(
        &data,
        &out,
        &["--samples", "2000", "--set", "oracle.mesh=\"clothed\""],
    );
    assert_eq!(r["samples"], 2000);
    let all = all_summary(&r);
    assert_eq!(all["category"], "all");
    assert_eq!(all["matched"], 9);
    assert!(f(all, "chamfer_cm") < 1e-3, "{all}");
    // The keypoints come from the body parameters, which a clothed mesh shares with its body.
    assert!(f(all, "mpjpe_cm") < 1e-3, "{all}");
    let scenes = r["graphs"][0]["exports"][0]["scenes"].as_array().unwrap();
    assert!(scenes
        .iter()
        .flat_map(|s| s["matched"].as_array().unwrap())
        .all(|p| p["kind"] == "clothed"));
    // Disturbed bodies: the surfaces move by centimetres, the exported contacts stay the truth's.
    let noisy = [
        "--samples",
        "2000",
        "--set",
        "oracle.pose_noise_rad=0.1",
        "--set",
        "oracle.translation_noise_m=0.05",
    ];
    let r = eval_oracle_ok(&data, &tmp.path().join("noisy"), &noisy);
    let rows = r["graphs"][0]["exports"][0]["summaries"]
        .as_array()
        .unwrap();
    let all = all_summary(&r);
    assert!(f(all, "chamfer_cm") > 1.0, "{all}");
    assert!(f(all, "root_error_cm") > 1.0, "{all}");
    // Joints move with the pose noise; the alignment removes the translation but not the pose.
    assert!(f(all, "mpjpe_cm") > 1.0, "{all}");
    let pa = f(all, "pa_mpjpe_cm");
    assert!(pa > 0.5 && pa < f(all, "mpjpe_cm"), "{all}");
    assert!(f(all, "pair_distance_error_pct") > 0.5, "{all}");
    let close = rows.iter().find(|s| s["category"] == "close").unwrap();
    assert_eq!(
        f(&close["contacts_predicted"]["signature"], "iou"),
        1.0,
        "{close}"
    );
    // The same seed gives the same noise.
    let again = eval_oracle_ok(&data, &tmp.path().join("noisy2"), &noisy);
    assert_eq!(f(all_summary(&again), "chamfer_cm"), f(all, "chamfer_cm"));
}

/// The PNG at `path`: its size and whether it holds more than one colour.
fn picture(path: &Path) -> (u32, u32, bool) {
    let img = image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgb8();
    let first = *img.get_pixel(0, 0);
    (img.width(), img.height(), img.pixels().any(|p| *p != first))
}

#[test]
fn graphs_evaluated_side_by_side() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    dataset(&data, 2, 128);
    // The oracle graph, and a copy of it whose truth is disturbed: the second must score worse.
    let oracle = std::fs::read_to_string(root().join("graph/graphs/oracle.toml")).unwrap();
    let noisy = oracle.replace(
        "exec = \"troupe-oracle\"",
        "exec = \"troupe-oracle\"\nconfig = { pose_noise_rad = 0.1, translation_noise_m = 0.05 }",
    );
    assert_ne!(noisy, oracle, "the oracle stage is configured");
    // with a second export: graphs with different numbers of exports side by side
    let noisy = noisy
        + "\n[[stage]]\nid = \"second\"\nexec = \"troupe-export\"\nconfig = { overlay = false }\n\
           inputs.frames = \"source.frames\"\ninputs.people = \"oracle.people\"\n\
           inputs.meshes = \"oracle.meshes\"\n";
    let noisy_graph = tmp.path().join("noisy.toml");
    std::fs::write(&noisy_graph, noisy).unwrap();
    let out = tmp.path().join("eval");
    // the same file twice gets a second label
    let o = eval(&[
        "--graph",
        "graph/graphs/oracle.toml",
        "--graph",
        noisy_graph.to_str().unwrap(),
        "--graph",
        "graph/graphs/oracle.toml",
        "--dataset",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--samples",
        "2000",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    for want in [
        "graph `oracle`, export `export`:",
        "graph `noisy`, export `export`:",
        "graph `noisy`, export `second`:",
        "graph `oracle-2`, export `export`:",
        "side by side (graph / export):",
        "oracle / export",
        "noisy / export",
        "noisy / second",
        "oracle-2 / export",
    ] {
        assert!(stdout.contains(want), "no {want:?} in\n{stdout}");
    }
    // one row per category in the side-by-side table, `all` last
    let side = stdout.split("side by side").nth(1).unwrap();
    let rows: Vec<&str> = side
        .lines()
        .skip(4)
        .take_while(|l| !l.trim().is_empty())
        .collect();
    assert_eq!(rows.len(), 6, "{side}");
    assert!(rows[5].starts_with("all"), "{side}");
    let r = report(&out);
    assert_eq!(r["format"], "troupe-eval/3");
    let graphs = r["graphs"].as_array().unwrap();
    let labels: Vec<&str> = graphs
        .iter()
        .map(|g| g["label"].as_str().unwrap())
        .collect();
    assert_eq!(labels, ["oracle", "noisy", "oracle-2"]);
    let all = |g: &serde_json::Value| {
        g["exports"][0]["summaries"]
            .as_array()
            .unwrap()
            .last()
            .unwrap()
            .clone()
    };
    assert!(f(&all(&graphs[0]), "chamfer_cm") < 1e-3);
    assert!(f(&all(&graphs[2]), "chamfer_cm") < 1e-3);
    assert!(
        f(&all(&graphs[1]), "chamfer_cm") > 1.0,
        "{}",
        all(&graphs[1])
    );
    // each graph ran into its own folder
    for label in labels {
        assert!(
            out.join("runs").join(label).join("run.log").is_file(),
            "{label}"
        );
        assert!(
            out.join("runs").join(label).join("exports/export").is_dir(),
            "{label}"
        );
    }
    // one CSV: a row per graph, export and category
    let csv = std::fs::read_to_string(out.join("eval.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 4 * 6, "{csv}");
    assert!(
        csv.lines()
            .nth(7)
            .unwrap()
            .starts_with("noisy,export,single,"),
        "{csv}"
    );
    // the picture, in both forms
    let (w, h, drawn) = picture(&out.join("compare.png"));
    assert_eq!((w, h), (1400, 900));
    assert!(drawn, "compare.png is blank");
    let svg = std::fs::read_to_string(out.join("compare.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("noisy / export") && svg.contains("CD@root"));
    // a broken graph among several: named, and nothing runs
    let again = tmp.path().join("again");
    let e = failed(eval(&[
        "--graph",
        "graph/graphs/oracle.toml",
        "--graph",
        "nowhere.toml",
        "--dataset",
        data.to_str().unwrap(),
        "--out",
        again.to_str().unwrap(),
    ]));
    assert!(
        e.contains("nowhere.toml") && e.contains("no such graph file"),
        "{e}"
    );
    assert!(
        !again.join("runs").exists(),
        "a graph ran before the broken one was named"
    );
}

#[test]
fn broken_graphs_and_empty_datasets_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out = tmp.path().join("out");
    let e = failed(eval_oracle(&empty, &out, &[]));
    assert!(
        e.contains("empty") && e.contains("nothing to evaluate"),
        "{e}"
    );
    let e = failed(eval(&[
        "--graph",
        "graph/graphs/oracle.toml",
        "--dataset",
        tmp.path().join("missing").to_str().unwrap(),
    ]));
    assert!(e.contains("missing") && e.contains("cannot read"), "{e}");
    // A data set to try graphs on.
    let data = tmp.path().join("data");
    std::fs::create_dir_all(data.join("scene")).unwrap();
    std::fs::write(data.join("scene/scene.json"), "{}").unwrap();
    image::RgbImage::new(8, 8)
        .save(data.join("scene/rgb.png"))
        .unwrap();
    let graphs = [
        (
            "unknown.toml",
            "name = \"x\"\n[[stage]]\nid = \"source\"\nexec = \"troupe-nonexistent\"\n",
            "does not check",
        ),
        (
            "noexport.toml",
            "name = \"x\"\n[[stage]]\nid = \"source\"\nexec = \"troupe-source\"\nconfig = { paths = [\"a.png\"] }\n",
            "no `troupe-export` stage",
        ),
        ("garbage.toml", "this is not toml [", "does not check"),
    ];
    for (name, body, expect) in graphs {
        let g = tmp.path().join(name);
        std::fs::write(&g, body).unwrap();
        let e = failed(eval(&[
            "--graph",
            g.to_str().unwrap(),
            "--dataset",
            data.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]));
        assert!(e.contains(name) && e.contains(expect), "{name}: {e}");
    }
    let e = failed(eval(&[
        "--graph",
        "nowhere.toml",
        "--dataset",
        data.to_str().unwrap(),
    ]));
    assert!(
        e.contains("nowhere.toml") && e.contains("no such graph file"),
        "{e}"
    );
    // A scene whose scene.json is broken: the run fails and the oracle's error names the file.
    let e = failed(eval_oracle(&data, &out, &[]));
    assert!(e.contains("scene.json"), "{e}");
    // Usage errors.
    let o = eval(&["--dataset", data.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--graph is required"));
}

#[test]
fn perturb_prints_a_row_per_level_and_export() {
    // The experiment's machinery on a graph without refinement (the real perturb.toml runs the
    // refine stage, too slow for the dev profile): `refined` is the oracle's output again.
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    dataset_of(&data, &[Category::Close], 1, 128);
    let graph = tmp.path().join("p.toml");
    let graph_text = pipeline(
        "p",
        r#"paths = [], intrinsics_file = "scene.json""#,
        &[
            stage("oracle"),
            stage("initial").exec("troupe-export"),
            stage("refined").exec("troupe-export"),
        ],
    );
    std::fs::write(&graph, graph_text).unwrap();
    let out = tmp.path().join("out");
    // `troupe perturb` of the graph on the data set into `out`, plus `extra`
    let perturb = |out: &Path, extra: &[&str]| {
        Command::new(binary("troupe-perturb"))
            .args(["--dataset", data.to_str().unwrap()])
            .args(["--graph", graph.to_str().unwrap()])
            .args(["--out", out.to_str().unwrap()])
            .args(extra)
            .current_dir(root())
            .output()
            .unwrap()
    };
    let o = perturb(&out, &["--levels", "0,0.1", "--samples", "1000"]);
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("before") && stdout.contains("after, truth contacts"),
        "{stdout}"
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("perturb.json")).unwrap()).unwrap();
    let rows = r["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 4, "2 levels x 2 exports");
    let cd = |i: usize| f(&rows[i]["summary"], "chamfer_cm");
    assert!(cd(0) < 1e-3 && cd(1) < 1e-3, "level 0");
    assert!(
        cd(2) > 1.0 && (cd(2) - cd(3)).abs() < 1e-9,
        "level 0.1: {} {}",
        cd(2),
        cd(3)
    );
    assert_eq!(
        std::fs::read_to_string(out.join("perturb.csv"))
            .unwrap()
            .lines()
            .count(),
        5
    );
    assert!(out.join("level_0.1/eval.json").is_file());
    // --set reaches the graph: a misspelt key is refused by name
    let o = perturb(
        &tmp.path().join("out_set"),
        &["--levels", "0", "--set", "oracle.pose_nois_rad=1"],
    );
    let stderr = failed(o);
    assert!(
        stderr.contains("has no config key `pose_nois_rad`"),
        "{stderr}"
    );
}

/// SIGTERM to `troupe eval` (sent to `troupe`, which becomes `troupe-eval`) while its graph runs:
/// the run is stopped as the launcher stops it (stages gone, shared memory removed), the command
/// exits 130 naming the stop, and no eval.json is written.
#[test]
fn sigterm_stops_the_graph_run_cleanly() {
    let (tmp, data) = temp_dataset(2);
    for b in [
        "troupe-eval",
        "troupe-source",
        "troupe-test-relay",
        "troupe-oracle",
        "troupe-export",
    ] {
        binary(b);
    }
    // the shipped oracle graph with a relay before the oracle that takes 400 ms a frame, so that
    // the run is surely going when it is stopped
    let oracle =
        std::fs::read_to_string(root().join("graph/graphs/oracle.toml")).expect("oracle.toml");
    let oracle_input = "exec = \"troupe-oracle\"\ninputs.frames = \"source.frames\"";
    assert!(oracle.contains(oracle_input), "{oracle}");
    let slow = oracle.replace(
        oracle_input,
        "exec = \"troupe-oracle\"\ninputs.frames = \"relay.frames\"",
    ) + "\n[[stage]]\nid = \"relay\"\nexec = \"troupe-test-relay\"\ninputs.frames = \"source.frames\"\nconfig = { delay_ms = 400 }\n";
    let graph = tmp.path().join("slow_oracle.toml");
    std::fs::write(&graph, slow).expect("write the graph");
    let out = tmp.path().join("out");
    let child = spawn_troupe(&[
        "eval",
        "--graph",
        graph.to_str().expect("UTF-8 path"),
        "--dataset",
        data.to_str().expect("UTF-8 path"),
        "--out",
        out.to_str().expect("UTF-8 path"),
    ]);
    let run_out = out.join("run");
    let relay = wait_for_pid(&run_out, "relay", Duration::from_secs(60));
    // SAFETY: kill with the pid of our own child.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
    }
    let r = wait_with_watchdog(child, Duration::from_secs(60));
    assert_eq!(r.status.code(), Some(130), "{}", r.stderr);
    assert!(
        r.stderr
            .contains("troupe eval: stopped by a signal; the run of"),
        "{}",
        r.stderr
    );
    let log = std::fs::read_to_string(run_out.join("run.log")).expect("run.log");
    assert!(
        log.contains("troupe: interrupted; all stages stopped, shared memory removed"),
        "{log}"
    );
    for pid in all_pids(&run_out) {
        assert!(!alive(pid), "process {pid} of the run is still alive");
    }
    assert!(!alive(relay));
    let run_id = run_id_in(&log).unwrap_or_else(|| panic!("no run id in:\n{log}"));
    let left = leftovers(&run_id);
    assert!(left.is_empty(), "files of the run remain: {left:?}");
    assert!(
        !out.join("eval.json").exists(),
        "a stopped eval wrote eval.json"
    );
}

/// A `troupe synth --video` sequence (made through the library, as the binary makes it) and one
/// still scene, through the oracle: the sequence is one run of its own, its frames are scored as
/// scenes (category `video`), and the truth fed back moves exactly as the truth (motion and
/// acceleration error 0, root error 0) with the switches that the oracle's per-frame person ids
/// give when actors enter or leave.
#[test]
fn video_sequences_through_the_oracle() {
    use troupe_synth::scene::video::{Motions, VideoOptions};
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    dataset_of(&data, &[Category::Single], 1, 96);
    let g = Generator::load(
        &root().join("models/body/anny_notoes.safetensors"),
        &root().join("assets/makehuman"),
    )
    .unwrap();
    let motions = Motions::load(&root().join("assets/motions"), &g.model).unwrap();
    let options = VideoOptions {
        width: 128,
        height: 128,
        frames: 6,
        fps: 30.0,
        split: "train".into(),
    };
    let plan = g.video_plan(&motions, 5, 0, &options).unwrap();
    let seq = data.join("video_00000");
    let mut in_view = Vec::new();
    for k in 0..options.frames {
        let f = g.video_frame(&motions, &plan, k).unwrap();
        write_scene(&g, &f.scene, &seq.join(format!("frame_{k:05}")), 5, 0).unwrap();
        in_view.push(f.actors);
    }
    std::fs::write(seq.join("sequence.json"), "{}").unwrap();
    let out = tmp.path().join("out");
    let o = eval(&[
        "--graph",
        "graph/graphs/oracle.toml",
        "--dataset",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("sequences:"), "{}", text(&o));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("eval.json")).unwrap()).unwrap();
    let e = &r["graphs"][0]["exports"][0];
    assert_eq!(e["scenes"].as_array().unwrap().len(), 1 + options.frames);
    let s = e["sequences"].as_array().unwrap();
    assert_eq!(s.len(), 2, "the sequence and `all`");
    assert_eq!(s[0]["name"], "video_00000");
    let observations: usize = in_view.iter().map(|v| v.len()).sum();
    assert_eq!(s[0]["truth_observations"], observations);
    assert_eq!(s[0]["matched_observations"], observations);
    for k in ["motion_error_cm", "acceleration_error_cm", "root_error_cm"] {
        if let Some(v) = s[0][k].as_f64() {
            assert!(v < 1e-3, "{k} {v}");
        }
    }
    // the oracle's person id is the truth's index in its frame: an actor switches whenever
    // its index changes between its matched frames
    let mut expected = 0;
    for a in 0..plan.actors.len() {
        let idx: Vec<usize> = in_view
            .iter()
            .filter_map(|v| v.iter().position(|&x| x == a))
            .collect();
        expected += idx.windows(2).filter(|w| w[0] != w[1]).count();
    }
    assert_eq!(s[0]["id_switches"], expected);
    let csv = std::fs::read_to_string(out.join("sequences.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "{csv}");
    assert!(out.join("run/sequences/video_00000/run.log").is_file());
}

#[test]
fn two_ablation_graphs_side_by_side() {
    // the shipped ablation graphs as a user runs them (the real pipeline): no refinement against
    // refinement without L_contact, on two close scenes
    for b in [
        "troupe-preprocess",
        "troupe-contact",
        "troupe-refine",
        "troupe-export",
    ] {
        binary(b);
    }
    let tmp = tempfile::tempdir().expect("temp dir");
    let data = tmp.path().join("data");
    dataset_of(&data, &[Category::Close], 2, 256);
    let out = tmp.path().join("eval");
    let o = eval(&[
        "--graph",
        "graph/graphs/ablation_no_refine.toml",
        "--graph",
        "graph/graphs/ablation_no_contact.toml",
        "--dataset",
        data.to_str().expect("UTF-8 path"),
        "--out",
        out.to_str().expect("UTF-8 path"),
        "--samples",
        "2000",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    for want in [
        "graph `ablation_no_refine`, export `export`:",
        "graph `ablation_no_contact`, export `export`:",
        "side by side (graph / export):",
    ] {
        assert!(stdout.contains(want), "no {want:?} in\n{stdout}");
    }
    // both column groups on one header line of the side-by-side table
    let side = stdout.split("side by side").nth(1).expect("side by side");
    assert!(
        side.lines()
            .nth(1)
            .is_some_and(|l| l.contains("ablation_no_refine / export")
                && l.contains("ablation_no_contact / export")),
        "{side}"
    );
    let r = report(&out);
    let graphs = r["graphs"].as_array().expect("graphs");
    let labels: Vec<&str> = graphs
        .iter()
        .map(|g| g["label"].as_str().expect("label"))
        .collect();
    assert_eq!(labels, ["ablation_no_refine", "ablation_no_contact"]);
    let all = |g: &serde_json::Value| {
        g["exports"][0]["summaries"]
            .as_array()
            .and_then(|rows| rows.last())
            .cloned()
            .expect("summaries")
    };
    let (plain, refined) = (all(&graphs[0]), all(&graphs[1]));
    assert!(f(&plain, "matched") > 0.0, "{plain}");
    // the graphs differ where they should: refinement moved the bodies
    assert_ne!(
        (f(&plain, "chamfer_cm"), f(&plain, "penetration_pct")),
        (f(&refined, "chamfer_cm"), f(&refined, "penetration_pct")),
        "refinement changed nothing: {plain}\n{refined}"
    );
    // the picture, in both forms, with both graphs
    let (w, h, drawn) = picture(&out.join("compare.png"));
    assert_eq!((w, h), (1400, 900));
    assert!(drawn, "compare.png is blank");
    let svg = std::fs::read_to_string(out.join("compare.svg")).expect("compare.svg");
    for label in [
        "ablation_no_refine / export",
        "ablation_no_contact / export",
    ] {
        assert!(svg.contains(label), "no {label:?} in compare.svg");
    }
}
