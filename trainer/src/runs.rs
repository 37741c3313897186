//! Run folders as the commands leave them: each kind's settings and
//! checkpointed state, what it trains, and reading it back, so that a
//! command reads another's run without depending on that command.

pub mod critic_fit;
pub mod dynamics;
pub mod harden;
pub mod lineage;
pub mod rs;
pub mod rs_logged;
pub mod selfplay;
pub mod win_curve;
