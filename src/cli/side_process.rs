//! The processes a launch or a replay starts beside its roster: the bridges, which a run's
//! participants do not depend on.

/// A process a run starts beside its roster (the Foxglove bridge): it takes no part in the
/// stepped clock, its failure is reported and never ends the run, and it is stopped once every
/// participant has exited.
pub struct SideProcess {
    pub name: String,
    /// Its subcommand and flags, before the run's common ones.
    pub args: Vec<String>,
    /// The participants start once it has said on `/health/<name>` that it is ready (at most
    /// the launch's `SIDE_READY_WAIT`): a bridge to another host that needs its peer before the run's first
    /// tick, which a stepped run would otherwise be far past.
    pub ready_first: bool,
}
