//! The `fsvd` binary: one subcommand per process or tool, each a thin shell over the library.

mod cli;

fn main() {
    std::process::exit(cli::main());
}
