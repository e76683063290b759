//! One module per subcommand group.
pub mod demo;
pub mod eval;
pub mod r#gen;
pub mod interrupt;
pub mod policy;
pub mod sim;
pub mod suite;
pub mod train;
pub mod train_hac;
pub mod vision;
