//! The command lines of the README and of `docs/` stay true: every `bench ...` line in
//! a code block or inline code names a command `bench` has, and every `--flag` on it is
//! one that command's `--help` lists. (The examples are not run: many take hours.)

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

fn help(words: &[&str]) -> Option<String> {
    let out = Command::new(env!("CARGO_BIN_EXE_bench")).args(words).arg("--help").output().expect("run bench");
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).into_owned())
}

/// The subcommand names a help text lists under "Commands:".
fn subcommands(help: &str) -> Vec<String> {
    help.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next().map(String::from))
        .collect()
}

/// Every `bench ...` command line of a markdown text: lines of code blocks and inline
/// code spans that start with `bench `.
fn command_lines(text: &str) -> Vec<String> {
    let mut out = vec![];
    let mut in_block = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            in_block = !in_block;
            continue;
        }
        if in_block {
            let l = line.trim_start().trim_start_matches("$ ");
            if let Some(rest) = l.strip_prefix("bench ") {
                out.push(rest.split('#').next().unwrap_or("").to_string());
            }
            continue;
        }
        for (k, span) in line.split('`').enumerate() {
            if k % 2 == 1
                && let Some(rest) = span.strip_prefix("bench ")
            {
                out.push(rest.to_string());
            }
        }
    }
    out
}

#[test]
fn every_bench_command_line_in_the_readme_and_docs_names_real_commands_and_flags() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut pages = vec![root.join("README.md")];
    let mut docs: Vec<_> = std::fs::read_dir(root.join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    docs.sort();
    assert!(docs.len() >= 10, "the reference pages are under docs/");
    pages.extend(docs);
    let top = help(&[]).expect("bench --help");
    let commands = subcommands(&top);
    let mut helps: BTreeMap<String, Option<String>> = BTreeMap::new();
    let (mut lines, mut bad) = (0, vec![]);
    for page in &pages {
        let text = std::fs::read_to_string(page).unwrap();
        let name = page.strip_prefix(root).unwrap().display().to_string();
        for line in command_lines(&text) {
            let words: Vec<&str> = line.split_whitespace().collect();
            // `bench --help`, `bench <command> --help`: the help itself, not a command line.
            let Some(&cmd) = words.first().filter(|w| !w.starts_with(['-', '<'])) else { continue };
            lines += 1;
            if !commands.iter().any(|c| c == cmd) {
                bad.push(format!("{name}: `bench {line}`: no command '{cmd}'"));
                continue;
            }
            let first = helps.entry(cmd.to_string()).or_insert_with(|| help(&[cmd])).clone().unwrap_or_default();
            // A nested command (`dataset stats`, `suite pairs`, `town map`).
            let path: Vec<&str> = match words.get(1) {
                Some(sub) if subcommands(&first).iter().any(|c| c == sub) => vec![cmd, sub],
                _ => vec![cmd],
            };
            let key = path.join(" ");
            let Some(text) = helps.entry(key.clone()).or_insert_with(|| help(&path)).clone() else {
                bad.push(format!("{name}: `bench {line}`: `bench {key} --help` fails"));
                continue;
            };
            for w in &words {
                let w = w.trim_matches(|c: char| "[](),.;|".contains(c));
                let Some(flag) = w.strip_prefix("--") else { continue };
                let flag: String = flag.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '-').collect();
                if !flag.is_empty() && flag != "help" && !text.contains(&format!("--{flag}")) {
                    bad.push(format!("{name}: `bench {line}`: `bench {key}` has no --{flag}"));
                }
            }
        }
    }
    assert!(lines > 50, "found only {lines} command lines");
    assert!(bad.is_empty(), "{} stale command lines:\n{}", bad.len(), bad.join("\n"));
}
