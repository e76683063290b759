//! `clothcorr sim …`
use clap::Subcommand;

#[derive(Subcommand)]
pub enum SimCommand {}

pub fn run(command: SimCommand) -> anyhow::Result<()> {
    match command {}
}
