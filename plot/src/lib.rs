//! What every picture dmat draws shares (the evaluation's charts and the
//! trainer's curves): the TrueType font its text is set in, and the legend.

mod font;
mod legend;

pub use font::font;
pub use legend::legend;

/// A picture could not be drawn (plotters' error, as text: its type is
/// generic over the drawing backend).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct DrawError(pub String);
