//! The docs kept honest: every relative link and image in README.md, CHANGELOG.md and docs/
//! resolves to a file, and every `sacmoe` command line they show (in a code block or a code
//! span) parses with this build's command line: its subcommand and flags exist and take what
//! is given.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use clap::{CommandFactory, Parser};

use crate::Cli;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().unwrap()
}

/// README.md, CHANGELOG.md and every Markdown file under docs/.
fn pages() -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|x| x == "md") {
                out.push(p);
            }
        }
    }
    let mut out = vec![root().join("README.md"), root().join("CHANGELOG.md")];
    walk(&root().join("docs"), &mut out);
    out.sort();
    out
}

/// The targets of `[text](target)` and `![alt](target)` in `text`, outside code.
fn link_targets(text: &str) -> Vec<String> {
    let prose = prose(text);
    let outside: String = prose.split('`').step_by(2).collect();
    let mut out = Vec::new();
    let mut rest = outside.as_str();
    while let Some(i) = rest.find("](") {
        rest = &rest[i + 2..];
        let Some(end) = rest.find(')') else { break };
        let target = rest[..end].split_whitespace().next().unwrap_or("").trim_matches(['<', '>']);
        out.push(target.to_string());
        rest = &rest[end..];
    }
    out
}

/// `text` without its fenced code blocks.
fn prose(text: &str) -> String {
    let mut fenced = false;
    let mut out = String::new();
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
        } else if !fenced {
            out.push_str(line);
            out.push('\n');
        }
    }
    out
}

/// The `sacmoe` command lines of `text`: lines of fenced blocks (other than Python and TOML)
/// and code spans that start with `./sacmoe ` or `sacmoe ` (after an optional `$ `), with
/// continuation lines joined and a trailing `# comment` dropped.
fn command_lines(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let (mut fence, mut pending) = (None::<String>, String::new());
    let start = |l: &str| {
        let l = l.trim().trim_start_matches("$ ");
        (l.starts_with("./sacmoe ") || l.starts_with("sacmoe ")).then(|| l.to_string())
    };
    for line in text.lines() {
        let t = line.trim_start();
        if let Some(lang) = t.strip_prefix("```") {
            fence = if fence.is_some() { None } else { Some(lang.trim().to_string()) };
            continue;
        }
        match &fence {
            Some(lang) if !["python", "toml", "text", "json"].contains(&lang.as_str()) => {
                let joined = if pending.is_empty() { start(line) } else { Some(format!("{pending} {}", line.trim())) };
                if let Some(l) = joined {
                    match l.strip_suffix('\\') {
                        Some(head) => pending = head.trim_end().to_string(),
                        None => {
                            out.push(l);
                            pending.clear();
                        }
                    }
                }
            }
            _ => {}
        }
    }
    // Code spans, which may run over a line break.
    for span in prose(text).split('`').skip(1).step_by(2) {
        if let Some(l) = start(&span.replace('\n', " ")) {
            out.push(l);
        }
    }
    out
}

/// `line` as the arguments clap sees, without a trailing comment or a pipe / redirection.
fn arguments(line: &str) -> Option<Vec<String>> {
    let words = shell_words::split(line).ok()?;
    let end = words.iter().position(|w| w.starts_with('#') || ["|", ">", "2>", "&&", ";", "&"].contains(&w.as_str()));
    let mut words: Vec<String> = words[..end.unwrap_or(words.len())].to_vec();
    words[0] = "sacmoe".into();
    Some(words)
}

#[test]
fn every_relative_link_and_image_in_the_docs_resolves() {
    let mut broken = Vec::new();
    let mut checked = 0;
    for page in pages() {
        let text = std::fs::read_to_string(&page).unwrap();
        for target in link_targets(&text) {
            let path = target.split('#').next().unwrap_or("");
            if path.is_empty() || target.contains("://") || target.starts_with("mailto:") {
                continue;
            }
            checked += 1;
            if !page.parent().unwrap().join(path).exists() {
                broken.push(format!("{}: {target}", page.strip_prefix(root()).unwrap().display()));
            }
        }
    }
    assert!(checked > 10, "only {checked} links found: is the link parser right?");
    assert!(broken.is_empty(), "links that resolve to nothing:\n{}", broken.join("\n"));
}

#[test]
fn every_sacmoe_command_line_in_the_docs_parses() {
    let mut bad = Vec::new();
    let mut checked = 0;
    for page in pages() {
        let text = std::fs::read_to_string(&page).unwrap();
        for line in command_lines(&text) {
            // A span that elides arguments ("...") shows a shape, not a command line.
            if line.contains("...") || line.contains('…') {
                continue;
            }
            let Some(args) = arguments(&line) else {
                bad.push(format!("{}: {line}: not a shell command line", page.display()));
                continue;
            };
            checked += 1;
            // `sacmoe plot` in a sentence names a command: it must exist.
            if args.len() == 2 {
                if Cli::command().find_subcommand(&args[1]).is_none() {
                    bad.push(format!("{}: {line}: no such command", page.strip_prefix(root()).unwrap().display()));
                }
                continue;
            }
            if let Err(e) = Cli::try_parse_from(&args) {
                if !matches!(e.kind(), clap::error::ErrorKind::DisplayHelp | clap::error::ErrorKind::DisplayVersion) {
                    let first = e.to_string().lines().next().unwrap_or("").to_string();
                    bad.push(format!("{}: {line}\n    {first}", page.strip_prefix(root()).unwrap().display()));
                }
            }
        }
    }
    assert!(checked > 20, "only {checked} command lines found: is the scanner right?");
    assert!(bad.is_empty(), "command lines this build does not parse:\n{}", bad.join("\n"));
}

#[test]
fn the_scanners_find_what_they_should() {
    let text = "See [a](a.md#x), ![i](img/i.png) and `[not](code)`.\n```sh\n./sacmoe train --env pendulum \\\n    --steps 10  # short\n```\n```python\nsacmoe train --nope\n```\nRun `sacmoe eval --run DIR`.\n";
    assert_eq!(link_targets(text), ["a.md#x", "img/i.png"]);
    let lines = command_lines(text);
    assert_eq!(lines, ["./sacmoe train --env pendulum --steps 10  # short", "sacmoe eval --run DIR"]);
    let wrapped = command_lines("Run `./sacmoe eval --run DIR\n--episodes 3` once.");
    assert_eq!(wrapped, ["./sacmoe eval --run DIR --episodes 3"]);
    assert_eq!(arguments(&lines[0]).unwrap(), ["sacmoe", "train", "--env", "pendulum", "--steps", "10"]);
    assert!(Cli::try_parse_from(["sacmoe", "train", "--no-such-flag"]).is_err());
}
