//! Fig. 4 and Fig. 5: every crossing of the Monte Carlo study against the gap its
//! pedestrian accepted.

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crosswalk_law::ControllerParams;

use crate::scenario::Side;
use crate::study::StudyCrossing;
use crate::trial::TrialOutcome;

use super::kit::DrawResult;
use super::kit::*;
use super::FigureError;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Metric {
    MinDistance,
    AvgSpeed,
    PeakAccel,
}

impl Metric {
    const ALL: [Metric; 3] = [Metric::MinDistance, Metric::AvgSpeed, Metric::PeakAccel];

    fn title(self) -> &'static str {
        match self {
            Metric::MinDistance => "closest distance to the pedestrian",
            Metric::AvgSpeed => "average speed",
            Metric::PeakAccel => "peak |acceleration|",
        }
    }

    fn axis(self) -> &'static str {
        match self {
            Metric::MinDistance => "minimum distance (m)",
            Metric::AvgSpeed => "average speed (m/s)",
            Metric::PeakAccel => "peak |acceleration| (m/s²)",
        }
    }

    fn value(self, outcome: &TrialOutcome) -> f64 {
        match self {
            Metric::MinDistance => outcome.min_distance_m,
            Metric::AvgSpeed => outcome.avg_speed_mps,
            Metric::PeakAccel => outcome.peak_accel_mps2,
        }
    }
}

const LANES: [&str; 2] = ["A", "B"];

struct StudyFigure<'a> {
    title: String,
    /// This figure's side only.
    rows: Vec<&'a StudyCrossing>,
    methods: &'a [MethodStyle],
    gap_max_s: f64,
    /// `a_cmf`, drawn as a reference in the acceleration panels, m/s^2.
    comfort_accel_mps2: f64,
    /// Per metric, shared by both lanes so that they compare at a glance.
    y_ranges: [(f64, f64); 3],
}

impl<'a> StudyFigure<'a> {
    fn new(
        number: u8,
        side: Side,
        all_rows: &'a [StudyCrossing],
        methods: &'a [MethodStyle],
        gap_max_s: f64,
    ) -> StudyFigure<'a> {
        let rows: Vec<&StudyCrossing> = all_rows.iter().filter(|row| row.side == side).collect();
        let comfort_accel_mps2 = ControllerParams::SIMULATION.comfort_accel_mps2;
        let y_ranges = Metric::ALL.map(|metric| {
            let at_least = match metric {
                Metric::PeakAccel => comfort_accel_mps2 * 1.5,
                _ => 1.0,
            };
            padded_range(
                rows.iter().map(|row| metric.value(&row.outcome)),
                0.0,
                at_least,
            )
        });
        let where_from = match side {
            Side::Same => "on the same side of the road as the vehicle",
            Side::Opposite => "on the opposite side of the road from the vehicle",
        };
        StudyFigure {
            title: format!("Fig. {number}. Pedestrian enters the crosswalk {where_from}"),
            rows,
            methods,
            gap_max_s,
            comfort_accel_mps2,
            y_ranges,
        }
    }

    fn legend(&self) -> Vec<(Swatch, String)> {
        let mut entries: Vec<(Swatch, String)> = self
            .methods
            .iter()
            .map(|method| {
                let crossings = self
                    .rows
                    .iter()
                    .filter(|row| row.method.as_str() == method.name);
                let (n, collisions) = crossings.fold((0, 0), |(n, c), row| {
                    (n + 1, c + usize::from(row.outcome.collision))
                });
                let text = format!(
                    "{} ({n} crossings, {collisions} collision{})",
                    method.name,
                    if collisions == 1 { "" } else { "s" }
                );
                (Swatch::Marker(method.marker, method.color), text)
            })
            .collect();
        entries.push((Swatch::Collision, "collision".to_owned()));
        entries.push((
            Swatch::Dashed(REFERENCE),
            format!("a_cmf = {} m/s²", self.comfort_accel_mps2),
        ));
        entries
    }

    fn draw_panel<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        letter: char,
        metric: Metric,
        metric_index: usize,
        lane: &str,
    ) -> DrawResult<DB> {
        let (y_lo, y_hi) = self.y_ranges[metric_index];
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!("({letter}) Lane {lane}: {}", metric.title()),
                font(20.0),
            )
            .margin_top(6)
            .margin_bottom(4)
            .margin_left(8)
            .margin_right(22)
            .x_label_area_size(50)
            .y_label_area_size(66)
            .build_cartesian_2d(0.0..self.gap_max_s, y_lo..y_hi)?;
        draw_mesh(&mut chart, "accepted gap (s)", metric.axis())?;
        if metric == Metric::PeakAccel {
            let a = self.comfort_accel_mps2;
            chart.draw_series(DashedLineSeries::new(
                vec![(0.0, a), (self.gap_max_s, a)],
                9,
                6,
                REFERENCE.stroke_width(2),
            ))?;
        }
        let in_lane: Vec<&&StudyCrossing> =
            self.rows.iter().filter(|row| row.lane == lane).collect();
        let plot = chart.plotting_area();
        for method in self.methods {
            let style = method.color.mix(0.85).stroke_width(1);
            for row in in_lane
                .iter()
                .filter(|row| row.method.as_str() == method.name)
            {
                let point = (row.outcome.accepted_gap_s, metric.value(&row.outcome));
                if point.0.is_finite() && point.1.is_finite() {
                    draw_marker(plot, point, method.marker, style)?;
                }
            }
        }
        // Collisions on top, so none hides under the other markers.
        for row in in_lane.iter().filter(|row| row.outcome.collision) {
            let point = (row.outcome.accepted_gap_s, metric.value(&row.outcome));
            if point.0.is_finite() && point.1.is_finite() {
                plot.draw(&Cross::new(point, 5, COLLISION.stroke_width(2)))?;
            }
        }
        if in_lane.is_empty() {
            let (w, h) = plot.dim_in_pixel();
            let centre = (w as i32 / 2, h as i32 / 2);
            let (x, y) = plot.get_base_pixel();
            area.draw_text(
                "no crossings",
                &font(18.0)
                    .color(&REFERENCE)
                    .pos(Pos::new(HPos::Center, VPos::Center)),
                (
                    x - area.get_base_pixel().0 + centre.0,
                    y - area.get_base_pixel().1 + centre.1,
                ),
            )?;
        }
        Ok(())
    }
}

impl Figure for StudyFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, 1460)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let body = draw_header(
            root,
            &self.title,
            "one marker per simulated crossing; (a, b) closest distance, (c, d) average speed, \
             (e, f) peak |acceleration|",
            &self.legend(),
        )?;
        let panels = body.split_evenly((Metric::ALL.len(), LANES.len()));
        for (k, panel) in panels.iter().enumerate() {
            let (row, col) = (k / LANES.len(), k % LANES.len());
            let letter = char::from(b'a' + k as u8);
            self.draw_panel(panel, letter, Metric::ALL[row], row, LANES[col])?;
        }
        Ok(())
    }
}

/// Draws the paper's Fig. 4 (pedestrian from the vehicle's side) and Fig. 5 (from the
/// opposite side) from the study's crossings, into `out_dir` (created if missing):
/// `fig4_study_same_side.{svg,png}` and `fig5_study_opposite_side.{svg,png}`.
///
/// Every method present in `rows` is drawn (colour and marker per method, in a legend
/// with its crossing and collision counts); collisions are marked with a red cross.
/// Returns the paths written.
pub fn study_figures(rows: &[StudyCrossing], out_dir: &Path) -> Result<Vec<PathBuf>, FigureError> {
    if rows.is_empty() {
        return Err(FigureError::NoData {
            figure: "study figures",
            what: "no crossings",
        });
    }
    prepare(out_dir)?;
    let methods = method_styles(rows);
    let gap_max_s = rows
        .iter()
        .map(|row| row.outcome.accepted_gap_s)
        .filter(|gap| gap.is_finite())
        .fold(10.0_f64, f64::max)
        .ceil();
    let mut written = Vec::with_capacity(4);
    for (number, side, stem) in [
        (4, Side::Same, "fig4_study_same_side"),
        (5, Side::Opposite, "fig5_study_opposite_side"),
    ] {
        let figure = StudyFigure::new(number, side, rows, &methods, gap_max_s);
        written.extend(write_svg_and_png(&figure, out_dir, stem)?);
    }
    Ok(written)
}
