//! `clothcorr policy list | show NAME`: the presets, and any configuration resolved.

use clap::{Args, Subcommand};
use clothcorr_policies::config::{ResolvedPolicy, presets, resolve};

#[derive(Subcommand)]
pub enum PolicyCommand {
    /// The shipped presets, each with its compact label and the privileged information it reads.
    List,
    /// The resolved configuration of a preset, TOML file or compact label (with `--set`).
    Show(ShowArgs),
}

#[derive(Args)]
pub struct ShowArgs {
    /// A preset (`clothcorr policy list`), a TOML file, or a compact label (`ffan:snap=50`).
    pub name: String,
    /// Overrides, `key=value` (repeatable; docs/policies.md lists the keys).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// The policy that `--policy` and `--set` name, checked.
pub fn resolve_args(policy: &str, set: &[String]) -> anyhow::Result<ResolvedPolicy> {
    resolve(policy, set).map_err(|e| anyhow::anyhow!("--policy {policy}: {e}"))
}

/// `privileged: …` in words, or `none` (only what a depth camera gives).
pub fn privileged_words(r: &ResolvedPolicy) -> String {
    let p = r.config.privileges();
    if p.is_empty() {
        "none".to_owned()
    } else {
        p.iter().map(|p| p.describe()).collect::<Vec<_>>().join(", ")
    }
}

pub fn run(command: PolicyCommand) -> anyhow::Result<()> {
    match command {
        PolicyCommand::List => {
            for p in presets()? {
                let r = resolve(&p.name, &[])?;
                println!("{:<14} {}", p.name, p.description);
                println!("{:<14} label: {}", "", r.config.label());
                println!("{:<14} privileged: {}", "", privileged_words(&r));
            }
        }
        PolicyCommand::Show(args) => {
            let r = resolve_args(&args.name, &args.set)?;
            println!("# label: {}", r.config.label());
            if let Some(p) = &r.preset {
                println!("# preset: {p}");
            }
            println!("# privileged: {}", privileged_words(&r));
            print!("{}", r.config.to_toml());
        }
    }
    Ok(())
}
