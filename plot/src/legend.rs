//! The series' legend: one look for every chart.

use plotters::coord::CoordTranslate;
use plotters::prelude::*;

use crate::DrawError;

/// The series' legend at `pos`, on a translucent white box with a black border.
pub fn legend<'a, 'b: 'a, CT>(
    chart: &mut ChartContext<'a, BitMapBackend<'b>, CT>,
    pos: SeriesLabelPosition,
) -> Result<(), DrawError>
where
    CT: CoordTranslate,
{
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(pos)
        .draw()
        .map_err(|e| DrawError(e.to_string()))
}
