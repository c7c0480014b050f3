//! The README shows what the commands print, and its snippets run.
//!
//! **Sample outputs.** Each ```` ```text ```` block after a `<!-- output: NAME -->` marker in
//! README.md shows lines of what the README's commands print ([`SAMPLES`] says which lines of
//! which commands; `...` stands for lines left out). This test runs those commands through the
//! built binaries as the README types them (relative `raw/` and `store/` in a temporary folder,
//! the README's run names), at a tiny scale, and compares each shown line with the line the
//! commands print, with every number masked (`N`: times, rates, counts and losses depend on the
//! machine and the scale) and runs of spaces taken as one. A README line that drifts from the
//! commands (a renamed field, a new column, a changed wording) fails it.
//!
//! `RHP_README=write` (what `pipelines/readme-outputs.sh` runs) runs the commands at the README's
//! own scale instead and writes their lines into the README's blocks, then checks them.
//!
//! **Snippets.** Every ```` ```python ```` and ```` ```sql ```` block of the README runs against
//! the same store (as `store/`, and as `demo-store/` for the loader's lines), Python with the
//! repository's `python/` on its path; a block whose packages are not installed is skipped,
//! saying so (`pipelines/setup.sh` installs pyarrow, polars and DuckDB; torch is optional).
mod common;

use common::repo_root;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

/// One sample-output block of the README: its marker's name, the commands whose output it
/// shows ([`Scale::commands`]), and which lines it shows: for each, the start of the line
/// (masked, [`mask`]); the first line of the commands' output that starts so is shown.
struct Sample {
    name: &'static str,
    lines: &'static [&'static str],
}

const ELIDED: &str = "...";

/// The README's sample outputs.
const SAMPLES: [Sample; 6] = [
    Sample {
        name: "ingest",
        lines: &["synth highd:", "tracks: highD/", ELIDED, "tracks: N done"],
    },
    Sample {
        name: "features",
        lines: &["risk: N done", "windows: N done"],
    },
    Sample {
        name: "cluster",
        lines: &["rhp-cluster: highD-kN:", "intentions: N done"],
    },
    Sample {
        name: "train",
        lines: &[
            "training run rhp-highd:",
            "train: epoch N/N step",
            "epoch N/N:",
            ELIDED,
            "done: ",
        ],
    },
    Sample {
        name: "eval",
        lines: &[
            "eval: N done",
            "Table I (the paper's convention)",
            "dataset method windows",
            ELIDED,
            "highD rhp-highd ",
            "highD ca ",
            "highD cv ",
            ELIDED,
        ],
    },
    Sample {
        name: "check",
        lines: &[
            "ok eval/a-highd/test/metrics.parquet",
            ELIDED,
            "store: N files checked",
        ],
    },
];

/// `line` with every number masked as `N` (a `-` before a digit is the number's sign where
/// no letter or digit precedes it) and runs of whitespace as one space.
///
/// ```ignore
/// assert_eq!(mask("tracks: highD/03 (10652 rows, -1.33 s)"), "tracks: highD/N (N rows, N.N s)");
/// ```
fn mask(line: &str) -> String {
    let chars: Vec<char> = line.chars().collect();
    let mut out = String::new();
    let mut k = 0;
    while k < chars.len() {
        let c = chars[k];
        let sign = c == '-'
            && chars.get(k + 1).is_some_and(char::is_ascii_digit)
            && (k == 0 || !chars[k - 1].is_alphanumeric());
        if c.is_ascii_digit() || sign {
            k += 1;
            while k < chars.len() && chars[k].is_ascii_digit() {
                k += 1;
            }
            out.push('N');
        } else {
            out.push(c);
            k += 1;
        }
    }
    out.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The lines of `sample` picked from `output`: for each of its line starts, the first output
/// line that starts so (masked); `None` where none does.
fn pick(sample: &Sample, output: &str) -> Vec<Option<String>> {
    sample
        .lines
        .iter()
        .map(|start| {
            if *start == ELIDED {
                return Some(ELIDED.to_string());
            }
            output
                .lines()
                .find(|l| mask(l).starts_with(start))
                .map(|l| l.trim_end().to_string())
        })
        .collect()
}

/// The sizes the commands run at.
struct Scale {
    recordings: &'static str,
    minutes: &'static str,
    events: &'static str,
    k: &'static str,
    epochs: &'static str,
    /// Flags added to each training (a smaller network for the tiny scale).
    train_extra: &'static [&'static str],
}

/// The README's own scale (its commands as written).
const README_SCALE: Scale = Scale {
    recordings: "3",
    minutes: "2",
    events: "40",
    k: "100",
    epochs: "3",
    train_extra: &[],
};

/// A scale of seconds, for the check.
const TINY_SCALE: Scale = Scale {
    recordings: "1",
    minutes: "1",
    events: "12",
    k: "5",
    epochs: "1",
    train_extra: &["--d-model", "16", "--modes", "3", "--threads", "1"],
};

/// One command: the program and its arguments.
type CommandArgs = (&'static str, Vec<String>);

impl Scale {
    /// The README's commands at this scale, by sample: (program, arguments).
    fn commands(&self) -> Vec<(&'static str, Vec<CommandArgs>)> {
        let v = |args: &[&str]| args.iter().map(|a| a.to_string()).collect::<Vec<_>>();
        let intentions = format!("highD-k{}", self.k);
        let train = |run: &str, variant: &[&str]| {
            let mut a = v(&[
                "--store",
                "store",
                "--datasets",
                "highD",
                "--intentions",
                &intentions,
                "--run",
                run,
            ]);
            a.extend(v(variant));
            a.extend(v(&[
                "--epochs",
                self.epochs,
                "--batch",
                "16",
                "--seed",
                "7",
            ]));
            a.extend(v(self.train_extra));
            ("rhp-train", a)
        };
        let eval = |run: &str| {
            (
                "rhp-eval",
                v(&[
                    "--store",
                    "store",
                    "--run",
                    run,
                    "--datasets",
                    "highD,SHRP2",
                ]),
            )
        };
        vec![
            (
                "ingest",
                vec![
                    (
                        "rhp-ingest",
                        v(&[
                            "synth",
                            "highd",
                            "--out",
                            "raw/highD",
                            "--recordings",
                            self.recordings,
                            "--minutes",
                            self.minutes,
                            "--seed",
                            "7",
                        ]),
                    ),
                    (
                        "rhp-ingest",
                        v(&[
                            "synth",
                            "shrp2",
                            "--out",
                            "raw/SHRP2",
                            "--events",
                            self.events,
                            "--seed",
                            "7",
                        ]),
                    ),
                    (
                        "rhp-ingest",
                        v(&["highd", "--raw", "raw/highD", "--store", "store"]),
                    ),
                    (
                        "rhp-ingest",
                        v(&["shrp2", "--raw", "raw/SHRP2", "--store", "store"]),
                    ),
                ],
            ),
            (
                "features",
                vec![("rhp-features", v(&["--store", "store", "--stride", "5"]))],
            ),
            (
                "cluster",
                vec![(
                    "rhp-cluster",
                    v(&[
                        "--store",
                        "store",
                        "--datasets",
                        "highD",
                        "--k",
                        self.k,
                        "--seed",
                        "7",
                    ]),
                )],
            ),
            (
                "train",
                vec![
                    train("rhp-highd", &[]),
                    train("a-highd", &["--variant", "a"]),
                ],
            ),
            ("eval", vec![eval("rhp-highd"), eval("a-highd")]),
            ("check", vec![("rhp-check", v(&["--store", "store"]))]),
        ]
    }
}

/// Runs the README's commands at `scale` in `dir`: each sample's output (stderr then stdout
/// of each of its commands, in order).
fn run_commands(dir: &Path, scale: &Scale) -> BTreeMap<&'static str, String> {
    let mut outputs = BTreeMap::new();
    for (sample, commands) in scale.commands() {
        let mut text = String::new();
        for (program, args) in commands {
            let out = Command::new(common::binary(program))
                .args(&args)
                .current_dir(dir)
                .output()
                .unwrap();
            let (err, stdout) = (
                String::from_utf8_lossy(&out.stderr),
                String::from_utf8_lossy(&out.stdout),
            );
            assert!(
                out.status.success(),
                "{program} {}: {err}{stdout}",
                args.join(" ")
            );
            text.push_str(&err);
            text.push_str(&stdout);
        }
        outputs.insert(sample, text);
    }
    outputs
}

/// The README's sample blocks by marker name: (the line of the block's first content line,
/// its lines).
fn readme_blocks(readme: &str) -> BTreeMap<String, (usize, Vec<String>)> {
    let lines: Vec<&str> = readme.lines().collect();
    let mut blocks = BTreeMap::new();
    for (i, line) in lines.iter().enumerate() {
        let Some(name) = line
            .trim()
            .strip_prefix("<!-- output: ")
            .and_then(|r| r.strip_suffix(" -->"))
        else {
            continue;
        };
        assert_eq!(
            lines.get(i + 1).map(|l| l.trim()),
            Some("```text"),
            "README.md:{}: the marker of `{name}` is not followed by a ```text block",
            i + 1
        );
        let body: Vec<String> = lines[i + 2..]
            .iter()
            .take_while(|l| l.trim() != "```")
            .map(|l| l.to_string())
            .collect();
        blocks.insert(name.to_string(), (i + 3, body));
    }
    blocks
}

/// README.md with each sample's block replaced by `picked` lines.
fn rewrite_readme(readme: &str, picked: &BTreeMap<&str, Vec<String>>) -> String {
    let mut out = Vec::new();
    let mut lines = readme.lines();
    while let Some(line) = lines.next() {
        out.push(line.to_string());
        let name = line
            .trim()
            .strip_prefix("<!-- output: ")
            .and_then(|r| r.strip_suffix(" -->"));
        if let Some(new) = name.and_then(|n| picked.get(n)) {
            out.push(lines.next().unwrap_or_default().to_string());
            for old in lines.by_ref() {
                if old.trim() == "```" {
                    break;
                }
            }
            out.extend(new.iter().cloned());
            out.push("```".into());
        }
    }
    out.join("\n") + "\n"
}

/// Whether python3 imports every one of `modules` (with the repository's `python/` on its
/// path).
fn python_has(modules: &[String]) -> bool {
    Command::new("python3")
        .arg("-c")
        .arg(format!("import {}", modules.join(", ")))
        .env("PYTHONPATH", repo_root().join("python"))
        .output()
        .is_ok_and(|o| o.status.success())
}

/// The modules a Python snippet imports (`import a, b as c` and `from a.b import c`).
fn imports(code: &str) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for line in code.lines().map(str::trim) {
        let names: Vec<&str> = if let Some(rest) = line.strip_prefix("import ") {
            rest.split(',').collect()
        } else if let Some(rest) = line.strip_prefix("from ") {
            rest.split_whitespace().take(1).collect()
        } else {
            continue;
        };
        for n in names {
            let top = n.split_whitespace().next().unwrap_or_default();
            let top = top.split('.').next().unwrap_or_default().to_string();
            if !top.is_empty() && !out.contains(&top) {
                out.push(top);
            }
        }
    }
    out
}

/// The README's code blocks of `language`: (line of the fence, code).
fn code_blocks(readme: &str, language: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut current: Option<(usize, String)> = None;
    for (i, line) in readme.lines().enumerate() {
        let fence = line.trim_start().strip_prefix("```");
        match (&mut current, fence) {
            (None, Some(info)) if info.trim() == language => current = Some((i + 1, String::new())),
            (Some(_), Some(_)) => out.extend(current.take()),
            (Some((_, code)), None) => {
                code.push_str(line);
                code.push('\n');
            }
            _ => {}
        }
    }
    out
}

/// Runs every Python and SQL snippet of `readme` in `dir` (whose `store/` is the store): the
/// failures, and prints what was skipped and why.
fn run_snippets(readme: &str, dir: &Path) -> Vec<String> {
    let mut failures = Vec::new();
    let mut run = |at: usize, modules: Vec<String>, program: String| {
        let missing: Vec<String> = modules
            .into_iter()
            .filter(|m| !python_has(std::slice::from_ref(m)))
            .collect();
        if !missing.is_empty() {
            eprintln!(
                "skipped: the snippet of README.md:{at}: python3 lacks {} (pipelines/setup.sh installs pyarrow, polars and duckdb; torch is optional)",
                missing.join(", ")
            );
            return;
        }
        let file = dir.join(format!("snippet-{at}.py"));
        std::fs::write(&file, program).unwrap();
        let out = Command::new("python3")
            .arg(&file)
            .current_dir(dir)
            .env("PYTHONPATH", repo_root().join("python"))
            .output()
            .unwrap();
        if out.status.success() {
            eprintln!("ran: the snippet of README.md:{at}");
        } else {
            failures.push(format!(
                "README.md:{at}: {}",
                String::from_utf8_lossy(&out.stderr)
            ));
        }
    };
    for (at, code) in code_blocks(readme, "python") {
        run(at, imports(&code), code);
    }
    for (at, sql) in code_blocks(readme, "sql") {
        let program = format!(
            "import duckdb\nprint(duckdb.sql({}).fetchall())\n",
            serde_json::to_string(&sql).unwrap()
        );
        run(at, vec!["duckdb".into()], program);
    }
    failures
}

#[test]
fn the_readme_shows_what_the_commands_print_and_its_snippets_run() {
    let write = std::env::var("RHP_README").is_ok_and(|v| v == "write");
    let dir = tempfile::tempdir().unwrap();
    let outputs = run_commands(dir.path(), if write { &README_SCALE } else { &TINY_SCALE });
    let readme_path = repo_root().join("README.md");
    let mut readme = std::fs::read_to_string(&readme_path).unwrap();
    let mut problems = Vec::new();
    let mut picked: BTreeMap<&str, Vec<String>> = BTreeMap::new();
    for sample in &SAMPLES {
        let lines = pick(sample, &outputs[sample.name]);
        for (start, line) in sample.lines.iter().zip(&lines) {
            if line.is_none() {
                problems.push(format!(
                    "`{}`: the commands print no line starting `{start}`:\n{}",
                    sample.name, outputs[sample.name]
                ));
            }
        }
        picked.insert(sample.name, lines.into_iter().flatten().collect());
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
    if write {
        readme = rewrite_readme(&readme, &picked);
        std::fs::write(&readme_path, &readme).unwrap();
        eprintln!("wrote the sample outputs into {}", readme_path.display());
    }

    let blocks = readme_blocks(&readme);
    for sample in &SAMPLES {
        let Some((at, shown)) = blocks.get(sample.name) else {
            problems.push(format!(
                "README.md has no `<!-- output: {} -->` block",
                sample.name
            ));
            continue;
        };
        let printed = &picked[sample.name];
        let masked = |v: &[String]| v.iter().map(|l| mask(l)).collect::<Vec<_>>();
        if masked(shown) != masked(printed) {
            problems.push(format!(
                "README.md:{at}: the `{}` block differs from what the commands print (numbers aside; `pipelines/readme-outputs.sh` rewrites it):\n--- README\n{}\n--- printed\n{}",
                sample.name,
                shown.join("\n"),
                printed.join("\n")
            ));
        }
    }
    for name in blocks.keys() {
        if !SAMPLES.iter().any(|s| s.name == name) {
            problems.push(format!(
                "README.md: the block `{name}` is not a known sample"
            ));
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n\n"));

    // The snippets, on the same store (the loader's lines name it demo-store/).
    std::os::unix::fs::symlink("store", dir.path().join("demo-store")).unwrap();
    let failures = run_snippets(&readme, dir.path());
    assert!(
        failures.is_empty(),
        "README snippets that fail:\n{}",
        failures.join("\n")
    );
}

#[test]
fn masks_numbers_and_spaces() {
    assert_eq!(
        mask("tracks: highD/03 (10652 rows,   1.33 s)"),
        "tracks: highD/N (N rows, N.N s)"
    );
    assert_eq!(
        mask("val loss -1.25, rhp-highd k100"),
        "val loss N.N, rhp-highd kN"
    );
    assert_eq!(mask("inertia 1.391741e4 m^2"), "inertia N.NeN m^N");
    assert_eq!(mask("ETA 0:01:05"), "ETA N:N:N");
}

#[test]
fn picks_the_first_line_of_each_start_and_rewrites_blocks() {
    let sample = Sample {
        name: "x",
        lines: &["a: N done", ELIDED, "b:"],
    };
    let out = "c: 1\na: 3 done, 1 s  \na: 0 done\nb: one\nb: two\n";
    assert_eq!(
        pick(&sample, out),
        [
            Some("a: 3 done, 1 s".into()),
            Some(ELIDED.into()),
            Some("b: one".into())
        ]
    );
    let readme = "t\n<!-- output: x -->\n```text\nold\n```\nend\n";
    let mut picked = BTreeMap::new();
    picked.insert("x", vec!["new 1".to_string(), ELIDED.to_string()]);
    let new = rewrite_readme(readme, &picked);
    assert_eq!(
        new,
        "t\n<!-- output: x -->\n```text\nnew 1\n...\n```\nend\n"
    );
    let blocks = readme_blocks(&new);
    assert_eq!(
        blocks["x"],
        (4, vec!["new 1".to_string(), ELIDED.to_string()])
    );
    assert_eq!(
        imports("import numpy as np, pandas as pd\nfrom polars.x import y\n"),
        ["numpy", "pandas", "polars"]
    );
}
