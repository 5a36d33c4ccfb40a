//! `fsvd contract --python | --c-header`: the bindings a peer in another language builds on
//! (CONTRACT.md, "Connecting").

use anyhow::Result;
use clap::Args;
use fsvd::bus::bindings::{c_header, python_module};

#[derive(Args, Debug)]
#[group(required = true, multiple = false)]
pub struct ContractArgs {
    /// Print the Python module: a ctypes structure per type with its iceoryx2 `type_name()`,
    /// the constants, the service settings and openers that apply them.
    #[arg(long)]
    python: bool,
    /// Print the C header: a struct per type with its iceoryx2 type name, the constants.
    #[arg(long)]
    c_header: bool,
}

pub fn run(args: ContractArgs) -> Result<()> {
    let text = if args.python { python_module() } else { c_header() };
    super::print_line(text.trim_end())
}
