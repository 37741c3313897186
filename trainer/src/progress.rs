//! The progress bar every subcommand shows on stderr (hidden in tests).

use indicatif::{ProgressBar, ProgressStyle};

/// A bar of `len` `unit`s labelled `label`, already at `done`; hidden when `quiet`.
pub fn bar(quiet: bool, label: &str, unit: &str, len: usize, done: usize) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let b = ProgressBar::new(len as u64);
    b.set_style(
        ProgressStyle::with_template(&format!(
            "{{spinner}} {label} [{{elapsed_precise}}] {{bar:30}} {{pos}}/{{len}} {unit}  {{msg}}"
        ))
        .expect("valid template"),
    );
    b.set_position(done.min(len) as u64);
    b
}
