//! The `troupe` command line.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::file::{load_graph, Override};
use crate::launch::{run_graph, RunOptions, RunOutcome};
use crate::recording::{RerunSink, DEFAULT_VIEWER_URL};

const USAGE: &str = "\
troupe: reconstruct interacting, clothed people in 3D from images, as a graph of stage processes

Usage:
  troupe check FILE [--set stage.key=value ...]
      Check a graph file: executables, ports, message types, queue settings, config keys, cycles.
  troupe run FILE [--out DIR] [--rerun save|connect[=URL]|off] [--set stage.key=value ...] [--quiet]
      Run a graph until its sources end. --out defaults to `out`; --rerun defaults to `save`
      (one .rrd per stage under DIR/rerun/, and troupe.blueprint.rrd, the viewer layout; open them
      with `rerun DIR/rerun/*.rrd`).
      --set overrides one config value; a dotted key reaches into nested tables
      (`--set refine.weights.contact=800`), and tables merge with the stage's defaults key by key.
  troupe agent --name HOST --listen tcp/ADDRESS:PORT
      Run the stages a graph places on host HOST (`host = \"HOST\"` in the graph file)
      when a `troupe run` elsewhere asks; serves one run after another until Ctrl-C.

  troupe synth --category C --count N --seed S --out DIR
      Generate synthetic scenes of dressed, interacting people with ground truth (docs/synth.md).
  troupe eval --graph FILE --dataset DIR [--out DIR]
      Run a graph over synthetic scenes (or plain images) and score every export stage against the
      ground truth: CD, P2S, penetration, contact IoU, root error, depth order (docs/eval.md).
  troupe perturb --dataset DIR [--levels 0.05,0.1,0.2]
      The paper's pose-perturbation experiment: disturbed truth bodies before and after refinement.
  troupe X ...
      Runs the program `troupe-X ...` found beside `troupe` or on PATH.

Exit status: 0 done, 1 a stage failed, 2 bad command line or graph, 130 interrupted.
";

struct Args {
    command: String,
    file: Option<PathBuf>,
    out: PathBuf,
    rerun: RerunSink,
    overrides: Vec<Override>,
    quiet: bool,
}

fn parse(args: Vec<String>) -> Result<Args, String> {
    let mut it = args.into_iter();
    let command = it.next().ok_or("no command given")?;
    let mut a = Args {
        command,
        file: None,
        out: PathBuf::from("out"),
        rerun: RerunSink::Off,
        overrides: Vec::new(),
        quiet: false,
    };
    let mut rerun = String::from("save");
    while let Some(arg) = it.next() {
        let mut value = |name: &str| it.next().ok_or(format!("`{name}` needs a value"));
        match arg.as_str() {
            "--out" => a.out = PathBuf::from(value("--out")?),
            "--rerun" => rerun = value("--rerun")?,
            "--set" => a.overrides.push(value("--set")?.parse()?),
            "--quiet" => a.quiet = true,
            s if s.starts_with("--out=") => a.out = PathBuf::from(&s[6..]),
            s if s.starts_with("--rerun=") => rerun = s[8..].to_string(),
            s if s.starts_with("--set=") => a.overrides.push(s[6..].parse()?),
            s if s.starts_with('-') => return Err(format!("unknown option `{s}`")),
            s if a.file.is_none() => a.file = Some(PathBuf::from(s)),
            s => return Err(format!("unexpected argument `{s}`")),
        }
    }
    a.rerun = match rerun.as_str() {
        "save" => RerunSink::Save {
            dir: a.out.join("rerun"),
        },
        "off" => RerunSink::Off,
        "connect" => RerunSink::Connect {
            url: DEFAULT_VIEWER_URL.into(),
        },
        s if s.starts_with("connect=") => RerunSink::Connect {
            url: s["connect=".len()..].into(),
        },
        s => {
            return Err(format!(
                "`--rerun {s}`: choose from save, connect, connect=URL (e.g. {DEFAULT_VIEWER_URL}), off"
            ));
        }
    };
    Ok(a)
}

pub fn main() -> ExitCode {
    let raw: Vec<String> = std::env::args().skip(1).collect();
    let asks_help = |a: &String| a == "--help" || a == "-h" || a == "help";
    let is_core = raw.first().is_some_and(|c| c == "check" || c == "run");
    if raw.is_empty() || asks_help(&raw[0]) || (is_core && raw.iter().any(asks_help)) {
        eprint!("{USAGE}");
        return if raw.is_empty() {
            ExitCode::from(2)
        } else {
            ExitCode::SUCCESS
        };
    }
    if raw[0] == "agent" {
        return agent(&raw[1..]);
    }
    if !is_core {
        return run_extension(&raw[0]);
    }
    let args = match parse(raw) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("troupe: {e}\n\n{USAGE}");
            return ExitCode::from(2);
        }
    };
    match args.command.as_str() {
        "check" | "run" => {
            let Some(file) = &args.file else {
                eprintln!(
                    "troupe {}: give a graph file, e.g. `troupe {} graph/graphs/image.toml`",
                    args.command, args.command
                );
                return ExitCode::from(2);
            };
            let graph = match load_graph(file, &args.overrides) {
                Ok(g) => g,
                Err(errors) => {
                    eprintln!("{errors}");
                    eprintln!(
                        "troupe: {} problem(s) in {}",
                        errors.0.len(),
                        file.display()
                    );
                    return ExitCode::from(2);
                }
            };
            if args.command == "check" {
                println!(
                    "{}: ok, {} stages: {}",
                    file.display(),
                    graph.stages.len(),
                    graph
                        .stages
                        .iter()
                        .map(|s| s.id.as_str())
                        .collect::<Vec<_>>()
                        .join(" -> ")
                );
                return ExitCode::SUCCESS;
            }
            let options = RunOptions {
                out_dir: args.out.clone(),
                rerun: args.rerun.clone(),
                quiet: args.quiet,
            };
            match run_graph(&graph, &options) {
                Ok(RunOutcome::Completed) => {
                    if let RerunSink::Save { dir } = &options.rerun {
                        eprintln!(
                            "troupe: recording in {0}; open it with `rerun {0}/*.rrd`",
                            dir.display()
                        );
                    }
                    ExitCode::SUCCESS
                }
                Ok(RunOutcome::Interrupted) => {
                    eprintln!("troupe: interrupted; all stages stopped, shared memory removed");
                    ExitCode::from(130)
                }
                Ok(RunOutcome::Failed(why)) => {
                    eprintln!("troupe: {why}");
                    eprintln!("troupe: run stopped; the other stages were stopped and the run's shared memory removed");
                    ExitCode::FAILURE
                }
                Err(e) => {
                    eprintln!("troupe: {e:#}");
                    ExitCode::FAILURE
                }
            }
        }
        _ => unreachable!("only check and run are parsed"),
    }
}

/// `troupe agent --name HOST --listen ENDPOINT`.
fn agent(args: &[String]) -> ExitCode {
    let (mut name, mut listen) = (None, None);
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--name" => name = it.next().cloned(),
            "--listen" => listen = it.next().cloned(),
            "--help" | "-h" => {
                eprint!("{USAGE}");
                return ExitCode::SUCCESS;
            }
            s => {
                eprintln!("troupe agent: unexpected argument `{s}`\n\n{USAGE}");
                return ExitCode::from(2);
            }
        }
    }
    let (Some(name), Some(listen)) = (name, listen) else {
        eprintln!("troupe agent: give `--name HOST --listen tcp/ADDRESS:PORT`, e.g. `troupe agent --name gpu --listen tcp/192.168.1.20:7447`");
        return ExitCode::from(2);
    };
    match crate::remote::agent_main(&name, &listen) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("troupe agent: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// `troupe X ARGS` becomes the program `troupe-X ARGS` found beside `troupe` or on PATH (as git
/// does), so that tools such as `troupe synth` live in their own crates. The program replaces this
/// process (exec, as cargo does for its subcommands): same pid, so a signal sent to `troupe`
/// reaches the tool, and its exit status is the command's.
fn run_extension(command: &str) -> ExitCode {
    use std::os::unix::process::CommandExt;
    let name = format!("troupe-{command}");
    let Ok(exe) = crate::describe::find_executable(&name, std::path::Path::new(".")) else {
        eprintln!("troupe: unknown command `{command}`\n\n{USAGE}");
        return ExitCode::from(2);
    };
    let args: Vec<std::ffi::OsString> = std::env::args_os().skip(2).collect();
    // exec returns only when it failed
    let e = std::process::Command::new(&exe).args(&args).exec();
    eprintln!("troupe: cannot run {}: {e}", exe.display());
    ExitCode::FAILURE
}
