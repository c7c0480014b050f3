//! The README's commands work as written: every `rhp-*` command line in the `sh` code blocks of
//! README.md (and the option synopses of docs/stages.md) names subcommands and flags that the
//! built binary's help (`-h`) lists, gives a value to every flag that takes one (one of the listed
//! values where `--help` lists them) and none to a switch; every script it runs exists; and the
//! README shows every CLI.
//!
//! The binaries are the ones cargo built beside this test (`target/<profile>/`): `cargo test
//! --workspace` builds them; after `cargo test -p rhp-tests` alone, build them first with
//! `cargo build --workspace --bins`. A binary older than one of its sources (cargo's dep-info
//! file beside it) is reported as stale rather than checked.
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The workspace's binaries and the commands the README must show.
const BINARIES: [&str; 6] = [
    "rhp-ingest",
    "rhp-features",
    "rhp-cluster",
    "rhp-train",
    "rhp-eval",
    "rhp-check",
];

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// One command line of a document: where it is and its words after shell-like splitting.
#[derive(Debug)]
struct CommandLine {
    /// `file:line` of the command's first line.
    at: String,
    words: Vec<String>,
}

/// The command lines of the `sh` / `bash` / `shell` code blocks of a Markdown text: continued
/// lines joined, comments dropped, split at `|`, `&&`, `||` and `;`, leading `VAR=value`
/// assignments removed.
fn shell_commands(file: &str, markdown: &str) -> Vec<CommandLine> {
    let mut commands = Vec::new();
    let mut in_shell = false;
    let mut in_other = false;
    let mut pending: Option<(usize, String)> = None;
    for (i, line) in markdown.lines().enumerate() {
        let fence = line.trim_start();
        if let Some(info) = fence.strip_prefix("```") {
            if in_shell || in_other {
                in_shell = false;
                in_other = false;
            } else if matches!(info.trim(), "sh" | "bash" | "shell") {
                in_shell = true;
            } else {
                in_other = true;
            }
            continue;
        }
        if !in_shell {
            continue;
        }
        let (start, mut text) = pending.take().unwrap_or((i + 1, String::new()));
        match line.strip_suffix('\\') {
            Some(head) => {
                text.push_str(head);
                text.push(' ');
                pending = Some((start, text));
            }
            None => {
                text.push_str(line);
                for words in split_commands(&text) {
                    commands.push(CommandLine {
                        at: format!("{file}:{start}"),
                        words,
                    });
                }
            }
        }
    }
    commands
}

/// Splits one shell line into the words of its commands (quotes and backslashes as the shell
/// reads them; `#` at the start of a word begins a comment).
fn split_commands(line: &str) -> Vec<Vec<String>> {
    let mut commands = vec![Vec::new()];
    let mut word: Option<String> = None;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '\'' => {
                let w = word.get_or_insert_with(String::new);
                for q in chars.by_ref() {
                    if q == '\'' {
                        break;
                    }
                    w.push(q);
                }
            }
            '"' => {
                let w = word.get_or_insert_with(String::new);
                while let Some(q) = chars.next() {
                    match q {
                        '"' => break,
                        '\\' => w.extend(chars.next()),
                        _ => w.push(q),
                    }
                }
            }
            '\\' => word.get_or_insert_with(String::new).extend(chars.next()),
            '#' if word.is_none() => break,
            // `a|b` inside a word is a synopsis' alternatives, not a pipe.
            '|' | '&' if word.is_some() => word.get_or_insert_with(String::new).push(c),
            '|' | '&' | ';' => {
                if c != ';' && chars.peek() == Some(&c) {
                    chars.next();
                }
                commands
                    .last_mut()
                    .expect("never empty")
                    .extend(word.take());
                commands.push(Vec::new());
            }
            c if c.is_whitespace() => commands
                .last_mut()
                .expect("never empty")
                .extend(word.take()),
            c => word.get_or_insert_with(String::new).push(c),
        }
    }
    commands.last_mut().expect("never empty").extend(word);
    commands
        .into_iter()
        .map(|words| {
            let words: Vec<String> = words.into_iter().skip_while(|w| is_assignment(w)).collect();
            without_redirections(words)
        })
        .filter(|words| !words.is_empty())
        .collect()
}

/// The words without their redirections (`> out.json`, `2>&1`, `<in`).
fn without_redirections(words: Vec<String>) -> Vec<String> {
    let mut kept = Vec::new();
    let mut words = words.into_iter();
    while let Some(w) = words.next() {
        let operator = w.trim_start_matches(|c: char| c.is_ascii_digit() || c == '&');
        if operator.starts_with(['>', '<']) {
            // `>` alone: its target is the next word; `>out` and `2>&1` carry theirs.
            if operator.trim_start_matches(['>', '<']).is_empty() {
                words.next();
            }
        } else {
            kept.push(w);
        }
    }
    kept
}

fn is_assignment(word: &str) -> bool {
    word.split_once('=').is_some_and(|(name, _)| {
        !name.is_empty()
            && !name.starts_with('-')
            && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
    })
}

/// What one `--help` page offers.
#[derive(Debug, Default)]
struct Help {
    subcommands: BTreeSet<String>,
    /// Flag (`--store`, `-h`) -> whether it takes a value.
    flags: BTreeMap<String, bool>,
    /// Flag -> its listed values, where `--help` lists them.
    values: BTreeMap<String, Vec<String>>,
}

/// Ends the option `current` of a help page: records the values its description lists.
fn finish_option(current: &mut Option<(Vec<String>, String)>, help: &mut Help) {
    if let Some((names, text)) = current.take() {
        let text = text.split_whitespace().collect::<Vec<_>>().join(" ");
        if let Some((list, _)) = text
            .split_once("[possible values: ")
            .and_then(|(_, rest)| rest.split_once(']'))
        {
            let values: Vec<String> = list.split(", ").map(str::to_string).collect();
            for n in names {
                help.values.insert(n, values.clone());
            }
        }
    }
}

/// Reads clap's short help (`-h`): the `Commands:` section and every option line.
fn parse_help(text: &str) -> Help {
    let mut help = Help::default();
    let mut section = "";
    // The option whose description lines follow, and those lines.
    let mut current: Option<(Vec<String>, String)> = None;
    for line in text.lines() {
        if !line.starts_with(' ') && line.ends_with(':') {
            finish_option(&mut current, &mut help);
            section = line.trim_end_matches(':');
            continue;
        }
        let trimmed = line.trim_start();
        match section {
            "Commands" if line.starts_with("  ") && !trimmed.is_empty() => {
                let name = trimmed.split_whitespace().next().unwrap_or_default();
                help.subcommands.insert(name.to_string());
            }
            // clap indents an option by 2 (`-h, --help`) or 6 (`    --store`) spaces, and the
            // description lines below it by more.
            "Options" if trimmed.starts_with('-') && line.len() - trimmed.len() <= 6 => {
                finish_option(&mut current, &mut help);
                // `-h, --help  Print help` or `      --store <STORE>  The store root`.
                let (spec, description) = trimmed.split_once("  ").unwrap_or((trimmed, ""));
                let takes_value = spec.contains('<');
                let names: Vec<String> = spec
                    .split([',', ' '])
                    .filter(|w| w.starts_with('-'))
                    .map(|w| w.trim_end_matches("...").to_string())
                    .collect();
                for n in &names {
                    help.flags.insert(n.clone(), takes_value);
                }
                current = Some((names, description.to_string()));
            }
            "Options" => {
                if let Some((_, text)) = current.as_mut() {
                    text.push(' ');
                    text.push_str(trimmed);
                }
            }
            _ => {}
        }
    }
    finish_option(&mut current, &mut help);
    help
}

/// The built binaries and the `-h` pages read so far, by binary and subcommand path.
struct Binaries {
    dir: PathBuf,
    pages: BTreeMap<Vec<String>, Result<Help, String>>,
    /// The binaries' errors already reported (a missing binary is one problem, not one per line).
    reported: BTreeSet<String>,
}

impl Binaries {
    fn beside_this_test() -> Self {
        let exe = std::env::current_exe().expect("the test knows its path");
        // target/<profile>/deps/<test> -> target/<profile>/
        let dir = exe
            .parent()
            .and_then(Path::parent)
            .expect("the test lies in target/<profile>/deps/")
            .to_path_buf();
        Binaries {
            dir,
            pages: BTreeMap::new(),
            reported: BTreeSet::new(),
        }
    }

    fn path(&self, binary: &str) -> PathBuf {
        self.dir
            .join(format!("{binary}{}", std::env::consts::EXE_SUFFIX))
    }

    /// The `-h` page of `path` (a binary and its subcommands); why there is none, the first time
    /// it is asked for (`Err(None)` after that).
    fn help(&mut self, path: &[String]) -> Result<&Help, Option<String>> {
        if !self.pages.contains_key(path) {
            let page = self.read_help(path);
            self.pages.insert(path.to_vec(), page);
        }
        match &self.pages[path] {
            Ok(help) => Ok(help),
            Err(e) if self.reported.insert(e.clone()) => Err(Some(e.clone())),
            Err(_) => Err(None),
        }
    }

    fn read_help(&self, path: &[String]) -> Result<Help, String> {
        let binary = self.path(&path[0]);
        if !binary.is_file() {
            return Err(format!(
                "{} is not built: run `cargo build --workspace --bins` (`cargo test --workspace` builds it)",
                binary.display()
            ));
        }
        if let Some(source) = newer_source(&binary) {
            return Err(format!(
                "{} is older than its source {}: run `cargo build --workspace --bins`",
                binary.display(),
                source.display()
            ));
        }
        let out = Command::new(&binary)
            .args(&path[1..])
            .arg("-h")
            .output()
            .map_err(|e| format!("cannot run {}: {e}", binary.display()))?;
        if !out.status.success() {
            return Err(format!(
                "`{} -h` failed ({}): {}",
                path.join(" "),
                out.status,
                String::from_utf8_lossy(&out.stderr)
            ));
        }
        Ok(parse_help(&String::from_utf8_lossy(&out.stdout)))
    }
}

/// A source of `binary` (from cargo's dep-info file `<binary>.d` beside it) modified after the
/// binary was linked, if any; none where there is no dep-info file.
fn newer_source(binary: &Path) -> Option<PathBuf> {
    let built = std::fs::metadata(binary).and_then(|m| m.modified()).ok()?;
    let dep_info = std::fs::read_to_string(binary.with_extension("d")).ok()?;
    // `target: src1 src2 ...`, spaces in paths escaped as `\ `.
    let (_, sources) = dep_info.split_once(": ")?;
    let sources = sources.replace("\\\n", " ").replace("\\ ", "\u{0}");
    sources
        .split_whitespace()
        .map(|s| PathBuf::from(s.replace('\u{0}', " ")))
        .find(|s| {
            std::fs::metadata(s)
                .and_then(|m| m.modified())
                .is_ok_and(|modified| modified > built)
        })
}

/// Checks one command line against the binaries' help; pushes what is wrong onto `problems`.
fn check_command(command: &CommandLine, binaries: &mut Binaries, problems: &mut Vec<String>) {
    let words = &command.words;
    let program = words[0].rsplit('/').next().unwrap_or_default();
    let mut fail =
        |what: String| problems.push(format!("{}: `{}`: {what}", command.at, words.join(" ")));
    if !program.starts_with("rhp-") {
        // Another program: a script of this repository must exist.
        let script = repo_root().join(&words[0]);
        if words[0].contains('/') && !words[0].starts_with('$') && !script.exists() {
            fail(format!("{} does not exist", words[0]));
        }
        return;
    }
    if !BINARIES.contains(&program) {
        fail(format!(
            "no binary `{program}` (the binaries: {})",
            BINARIES.join(", ")
        ));
        return;
    }
    // Synopses write optional parts as `[--flag VALUE]` and alternatives as `a|b`.
    let args: Vec<String> = words[1..]
        .iter()
        .map(|w| w.trim_start_matches('[').trim_end_matches(']').to_string())
        .filter(|w| !w.is_empty())
        .collect();
    let mut path = vec![program.to_string()];
    let mut i = 0;
    while i < args.len() && !args[i].starts_with('-') {
        match binaries.help(&path) {
            Err(e) => return e.into_iter().for_each(&mut fail),
            Ok(help) if help.subcommands.contains(&args[i]) => path.push(args[i].clone()),
            Ok(_) => {
                return fail(format!(
                    "`{}` has no subcommand `{}`",
                    path.join(" "),
                    args[i]
                ));
            }
        }
        i += 1;
    }
    let help = match binaries.help(&path) {
        Err(e) => return e.into_iter().for_each(&mut fail),
        Ok(help) => help,
    };
    let shown = path.join(" ");
    while i < args.len() {
        let (flag, inline) = match args[i].split_once('=') {
            Some((f, v)) if f.starts_with("--") => (f.to_string(), Some(v.to_string())),
            _ => (args[i].clone(), None),
        };
        i += 1;
        if !flag.starts_with('-') {
            fail(format!(
                "`{flag}` is neither a flag of `{shown}` nor a flag's value"
            ));
            continue;
        }
        let Some(&takes_value) = help.flags.get(&flag) else {
            fail(format!("`{shown} -h` lists no `{flag}`"));
            // Its value, if it has one, is not a second problem.
            if inline.is_none() && i < args.len() && !args[i].starts_with('-') {
                i += 1;
            }
            continue;
        };
        let value = match (takes_value, inline) {
            (true, Some(v)) => v,
            (true, None) if i < args.len() && !args[i].starts_with("--") => {
                i += 1;
                args[i - 1].clone()
            }
            (true, None) => {
                fail(format!("`{flag}` takes a value"));
                continue;
            }
            (false, Some(_)) => {
                fail(format!("`{flag}` is a switch: it takes no value"));
                continue;
            }
            (false, None) => continue,
        };
        if let Some(listed) = help.values.get(&flag) {
            for alternative in value.split('|') {
                let known = |v: &str| listed.iter().any(|l| l == v);
                if !known(alternative) && !alternative.split(',').all(known) {
                    fail(format!(
                        "`{flag} {alternative}`: not one of its values ({})",
                        listed.join(", ")
                    ));
                }
            }
        }
    }
}

fn commands_of(file: &str) -> Vec<CommandLine> {
    let text = std::fs::read_to_string(repo_root().join(file))
        .unwrap_or_else(|e| panic!("cannot read {file}: {e}"));
    shell_commands(file, &text)
}

fn problems_of(commands: &[CommandLine]) -> Vec<String> {
    let mut binaries = Binaries::beside_this_test();
    let mut problems = Vec::new();
    for c in commands {
        check_command(c, &mut binaries, &mut problems);
    }
    problems
}

#[test]
fn the_readme_commands_match_the_clis() {
    let mut commands = commands_of("README.md");
    let shown: BTreeSet<&str> = commands
        .iter()
        .filter_map(|c| c.words[0].rsplit('/').next())
        .collect();
    let missing: Vec<&str> = BINARIES
        .iter()
        .copied()
        .filter(|b| !shown.contains(b))
        .collect();
    assert!(
        missing.is_empty(),
        "README.md shows no example of {missing:?}"
    );
    for script in ["pipelines/demo.sh", "pipelines/test.sh"] {
        assert!(
            commands.iter().any(|c| c.words == [script]),
            "README.md no longer shows the command `{script}`"
        );
    }
    commands.extend(commands_of("docs/stages.md"));
    let problems = problems_of(&commands);
    assert!(
        problems.is_empty(),
        "{} command(s) of the docs do not match the CLIs:\n{}",
        problems.len(),
        problems.join("\n")
    );
}

/// The checker itself: each kind of mistake is caught, and a correct line passes.
#[test]
fn wrong_commands_are_caught() {
    let markdown = "text\n```sh\n\
        rhp-check --store store --json          # correct\n\
        rhp-check --stor store\n\
        rhp-check --json yes\n\
        rhp-check --store\n\
        rhp-ingest synth hghd --out raw\n\
        RHP_FONT=f.ttf rhp-checks --store s && pipelines/nothing.sh\n\
        rhp-ingest highd \\\n  --raw raw --store store --hz=5 2>&1 | tail -1 > out\n\
        ```\n```python\nrhp-check --nonsense\n```\n";
    let commands = shell_commands("doc.md", markdown);
    assert_eq!(commands.len(), 9, "{commands:?}");
    assert_eq!(commands[5].words, ["rhp-checks", "--store", "s"]);
    assert_eq!(commands[7].at, "doc.md:9");
    let ingest = [
        "rhp-ingest",
        "highd",
        "--raw",
        "raw",
        "--store",
        "store",
        "--hz=5",
    ];
    assert_eq!(commands[7].words, ingest);
    assert_eq!(commands[8].words, ["tail", "-1"]);
    let problems = problems_of(&commands);
    let wrong: Vec<&str> = problems
        .iter()
        .map(|p| p.split_once(':').map_or("", |(_, rest)| rest))
        .map(|rest| rest.split_once(':').map_or("", |(line, _)| line))
        .collect();
    assert_eq!(wrong, ["4", "5", "6", "7", "8", "8"], "{problems:#?}");
}

#[test]
fn help_pages_parse() {
    let help = parse_help(
        "Usage: x [OPTIONS] <COMMAND>\n\nCommands:\n  highd  Ingest\n  help   Print this\n\n\
         Options:\n      --store <STORE>      The store root [default: store]\n\
         \x20     --split <SPLIT>      Split [default: train] [possible values: train, val,\n\
         \x20                          test]\n  -h, --help               Print help\n",
    );
    assert_eq!(
        help.subcommands.iter().collect::<Vec<_>>(),
        ["help", "highd"]
    );
    assert_eq!(help.flags.get("--store"), Some(&true));
    assert_eq!(help.flags.get("-h"), Some(&false));
    assert_eq!(help.flags.get("--help"), Some(&false));
    assert_eq!(help.values["--split"], ["train", "val", "test"]);
}
