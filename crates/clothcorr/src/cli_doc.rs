//! `docs/cli.md`, generated from the clap definitions: every command, its flags and their
//! defaults. `clothcorr cli-doc > docs/cli.md` rewrites it; a test fails when it is stale.

use std::fmt::Write;

use clap::Command;

/// The Markdown reference of `cli` and all its subcommands.
pub fn markdown(cli: &Command) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# Command-line reference\n");
    let _ = writeln!(
        out,
        "Generated from the binary's own definitions by `cargo run --release -- cli-doc > docs/cli.md`;\n\
         `cargo test -p clothcorr` fails when this file is stale. Policies and their keys: [policies.md](policies.md).\n"
    );
    let mut commands = Vec::new();
    collect(cli, String::new(), &mut commands);
    let _ = writeln!(out, "| command | what it does |\n| --- | --- |");
    for (path, cmd) in &commands {
        if cmd.get_subcommands().next().is_none() {
            let _ = writeln!(out, "| [`{path}`](#{}) | {} |", anchor(path), about(cmd));
        }
    }
    for (path, cmd) in &commands {
        if cmd.get_subcommands().next().is_some() {
            continue;
        }
        let _ = writeln!(out, "\n## `{path}`\n");
        let long = cmd.get_long_about().or(cmd.get_about()).map(|s| s.to_string());
        if let Some(text) = long {
            let _ = writeln!(out, "{}\n", text.trim());
        }
        let _ = writeln!(out, "```text\n{}\n```", usage(path, cmd));
        let args: Vec<_> =
            cmd.get_arguments().filter(|a| !a.is_hide_set() && a.get_id() != "help").collect();
        if args.is_empty() {
            continue;
        }
        let _ = writeln!(out, "\n| argument | default | meaning |\n| --- | --- | --- |");
        for a in args {
            let name = match (a.get_long(), a.get_short()) {
                (Some(l), _) => format!("--{l}"),
                (None, Some(s)) => format!("-{s}"),
                (None, None) => a.get_id().to_string().to_uppercase(),
            };
            let value = match a.get_value_names() {
                Some(names) if a.get_action().takes_values() => {
                    let v: Vec<String> = names.iter().map(|n| n.to_string()).collect();
                    if a.get_long().is_some() { format!(" {}", v.join(" ")) } else { String::new() }
                }
                _ => String::new(),
            };
            let default: Vec<String> =
                a.get_default_values().iter().map(|v| v.to_string_lossy().into_owned()).collect();
            let help = a
                .get_long_help()
                .or(a.get_help())
                .map(|h| h.to_string().replace('\n', " ").replace('|', "\\|"))
                .unwrap_or_default();
            let default =
                if default.is_empty() { String::new() } else { format!("`{}`", default.join(",")) };
            let choices: Vec<String> = if !a.get_action().takes_values() {
                Vec::new()
            } else {
                a.get_possible_values()
                    .iter()
                    .filter(|v| !v.is_hide_set())
                    .map(|v| format!("`{}`", v.get_name()))
                    .collect()
            };
            let help = match (help.is_empty(), choices.is_empty()) {
                (_, true) => help,
                (true, false) => format!("one of {}", choices.join(", ")),
                (false, false) => format!("{help} (one of {})", choices.join(", ")),
            };
            let _ = writeln!(out, "| `{name}{value}` | {default} | {help} |");
        }
    }
    out
}

fn collect<'a>(cmd: &'a Command, prefix: String, out: &mut Vec<(String, &'a Command)>) {
    let path = if prefix.is_empty() {
        cmd.get_name().to_owned()
    } else {
        format!("{prefix} {}", cmd.get_name())
    };
    for sub in cmd.get_subcommands().filter(|s| !s.is_hide_set()) {
        out.push((format!("{path} {}", sub.get_name()), sub));
        if sub.get_subcommands().next().is_some() {
            collect(sub, path.clone(), out);
        }
    }
}

fn about(cmd: &Command) -> String {
    cmd.get_about().map(|s| s.to_string().replace('|', "\\|")).unwrap_or_default()
}

fn anchor(path: &str) -> String {
    path.chars()
        .filter_map(|c| match c {
            ' ' | '-' => Some('-'),
            c if c.is_alphanumeric() => Some(c.to_ascii_lowercase()),
            _ => None,
        })
        .collect()
}

fn usage(path: &str, cmd: &Command) -> String {
    let mut cmd = cmd.clone().bin_name(path.to_owned());
    let text = cmd.render_usage().to_string();
    text.trim_start_matches("Usage: ").trim().to_owned()
}
