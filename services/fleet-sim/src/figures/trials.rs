//! Fig. 7: the six experimental trials, speed and acceleration against the distance to
//! the stopping point.

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use crosswalk_law::Mode;

use crate::scenario::Profile;
use crate::trial::TraceSample;

use super::kit::DrawResult;
use super::kit::*;
use super::FigureError;

/// Mode colours of the speed trace.
fn mode_color(mode: Mode) -> RGBColor {
    match mode {
        Mode::Driving => RGBColor(40, 40, 40),
        Mode::Yielding => BLUE_OI,
        Mode::HardBraking => COLLISION,
        Mode::SpeedUp => ORANGE_OI,
        Mode::FailSafe => PURPLE_OI,
    }
}

const ENTERS: RGBColor = RGBColor(0, 160, 0);
const LEAVES: RGBColor = BLACK;
const ACTUAL_ACCEL: RGBColor = BLUE_OI;
const COMMANDED_ACCEL: RGBColor = RGBColor(60, 60, 60);

/// Where the vehicle was (`d`, m) when the pedestrian started to cross (its first step
/// off the sidewalk: the instant it accepts its gap) and when it then left the roadway
/// `[0, roadway_width_m]`, if the trace saw either.
pub(super) fn crosswalk_events(
    trace: &[TraceSample],
    roadway_width_m: f64,
) -> (Option<f64>, Option<f64>) {
    let Some(waiting_at) = trace.first().map(|s| s.pedestrian_lateral_position_m) else {
        return (None, None);
    };
    let Some(start) = trace
        .iter()
        .position(|s| s.pedestrian_lateral_position_m != waiting_at)
    else {
        return (None, None);
    };
    let on_road =
        |s: &TraceSample| (0.0..=roadway_width_m).contains(&s.pedestrian_lateral_position_m);
    let leave = trace[start..]
        .iter()
        .skip_while(|s| !on_road(s))
        .find(|s| !on_road(s))
        .map(|s| s.distance_to_stop_m);
    // The step off is seen one sample after the vehicle's position that prompted it.
    let started = trace[start.saturating_sub(1)].distance_to_stop_m;
    (Some(started), leave)
}

/// The points of a polyline worth drawing at this chart's scale: Ramer-Douglas-Peucker
/// in pixels (one pixel of tolerance), then without the hairpins of a pixel or two that
/// are left. Besides making files smaller, this matters to the PNG: plotters joins wide
/// line segments with miters, and the miter of a hairpin (a 100 Hz trace dropping 100 px
/// and then rising 1 px) shoots out as a long spike.
fn simplified<DB: DrawingBackend>(chart: &Chart<'_, DB>, points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    const TOLERANCE_PX: f64 = 1.0;
    const HAIRPIN_PX: f64 = 3.0;
    if points.len() < 3 {
        return points.to_vec();
    }
    let pixels: Vec<(f64, f64)> = points
        .iter()
        .map(|p| {
            let (x, y) = chart.backend_coord(p);
            (f64::from(x), f64::from(y))
        })
        .collect();
    let mut keep = vec![false; points.len()];
    keep[0] = true;
    keep[points.len() - 1] = true;
    let mut spans = vec![(0, points.len() - 1)];
    while let Some((first, last)) = spans.pop() {
        let (a, b) = (pixels[first], pixels[last]);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let length = dx.hypot(dy);
        let distance = |p: (f64, f64)| {
            if length == 0.0 {
                (p.0 - a.0).hypot(p.1 - a.1)
            } else {
                (dy * (p.0 - a.0) - dx * (p.1 - a.1)).abs() / length
            }
        };
        let farthest = (first + 1..last)
            .map(|k| (k, distance(pixels[k])))
            .max_by(|x, y| x.1.total_cmp(&y.1));
        if let Some((k, d)) = farthest {
            if d > TOLERANCE_PX {
                keep[k] = true;
                spans.push((first, k));
                spans.push((k, last));
            }
        }
    }
    // Kept points, one per pixel, then the hairpins dropped: a point whose turn doubles
    // back (sharper than 60 degrees) along a segment shorter than `HAIRPIN_PX`.
    let mut kept: Vec<usize> = Vec::new();
    for k in (0..points.len()).filter(|&k| keep[k]) {
        if kept.last().is_none_or(|&last| pixels[last] != pixels[k]) {
            kept.push(k);
        }
    }
    let mut path: Vec<usize> = Vec::with_capacity(kept.len());
    for (n, &k) in kept.iter().enumerate() {
        let (Some(&before), Some(&after)) = (path.last(), kept.get(n + 1)) else {
            path.push(k);
            continue;
        };
        let (p, a, b) = (pixels[k], pixels[before], pixels[after]);
        let (to_a, to_b) = ((a.0 - p.0, a.1 - p.1), (b.0 - p.0, b.1 - p.1));
        let (len_a, len_b) = (to_a.0.hypot(to_a.1), to_b.0.hypot(to_b.1));
        let cos = (to_a.0 * to_b.0 + to_a.1 * to_b.1) / (len_a * len_b);
        let hairpin = len_a.min(len_b) < HAIRPIN_PX && cos > 0.5;
        if !hairpin {
            path.push(k);
        }
    }
    path.into_iter().map(|k| points[k]).collect()
}

/// A wide trace line drawn segment by segment with a dot at each joint: plotters' own
/// joins of wide lines leave notches in a PNG where a curve bends a little at a time.
fn draw_trace_line<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    points: &[(f64, f64)],
    color: RGBColor,
    width: u32,
) -> DrawResult<DB> {
    let points = simplified(chart, points);
    let style = color.stroke_width(width);
    chart.draw_series(
        points
            .windows(2)
            .map(|pair| PathElement::new(vec![pair[0], pair[1]], style)),
    )?;
    let radius = (width / 2).max(1);
    chart.draw_series(
        points
            .iter()
            .map(|&point| Circle::new(point, radius, color.filled())),
    )?;
    Ok(())
}

struct TrialsFigure<'a> {
    trials: &'a [(String, Vec<TraceSample>)],
    roadway_width_m: f64,
    /// Far end first: the vehicle travels left to right.
    d_range: (f64, f64),
    speed_range: (f64, f64),
    accel_range: (f64, f64),
}

impl<'a> TrialsFigure<'a> {
    fn new(trials: &'a [(String, Vec<TraceSample>)], roadway_width_m: f64) -> TrialsFigure<'a> {
        let samples = || trials.iter().flat_map(|(_, trace)| trace.iter());
        let (d_lo, d_hi) = padded_range(samples().map(|s| s.distance_to_stop_m), 0.0, 1.0);
        let speed_range = padded_range(samples().map(|s| s.speed_mps), 0.0, 1.0);
        let (a_lo, a_hi) = padded_range(
            samples().flat_map(|s| [s.commanded_accel_mps2, s.actual_accel_mps2]),
            0.0,
            1.0,
        );
        TrialsFigure {
            trials,
            roadway_width_m,
            d_range: ((d_hi / 5.0).ceil() * 5.0, (d_lo / 5.0).floor() * 5.0),
            speed_range,
            accel_range: (a_lo.min(-1.0), a_hi),
        }
    }

    fn legend(&self) -> Vec<(Swatch, String)> {
        let mut modes: Vec<Mode> = Mode::ALL
            .into_iter()
            .filter(|mode| {
                self.trials
                    .iter()
                    .any(|(_, trace)| trace.iter().any(|s| s.mode == *mode))
            })
            .collect();
        if modes.is_empty() {
            modes.push(Mode::Driving);
        }
        let mut entries: Vec<(Swatch, String)> = modes
            .into_iter()
            .map(|mode| (Swatch::Line(mode_color(mode), 3), format!("speed: {mode}")))
            .collect();
        entries.push((
            Swatch::Dashed(COMMANDED_ACCEL),
            "commanded accel".to_owned(),
        ));
        entries.push((Swatch::Line(ACTUAL_ACCEL, 2), "actual accel".to_owned()));
        entries.push((
            Swatch::Line(ENTERS, 2),
            "pedestrian starts to cross".to_owned(),
        ));
        entries.push((
            Swatch::Line(LEAVES, 2),
            "pedestrian leaves the road".to_owned(),
        ));
        entries
    }

    fn chart<'b, DB: DrawingBackend>(
        &self,
        area: &'b DrawingArea<DB, Shift>,
        caption: String,
        y_range: (f64, f64),
        y_desc: &str,
    ) -> DrawResult<DB, Chart<'b, DB>> {
        let mut chart = ChartBuilder::on(area)
            .caption(caption, font(19.0))
            .margin_top(4)
            .margin_bottom(2)
            .margin_left(8)
            .margin_right(22)
            .x_label_area_size(46)
            .y_label_area_size(62)
            .build_cartesian_2d(self.d_range.0..self.d_range.1, y_range.0..y_range.1)?;
        draw_mesh(&mut chart, "distance to the stopping point d (m)", y_desc)?;
        Ok(chart)
    }

    /// The stopping point and the pedestrian's crosswalk events, as vertical lines.
    fn draw_markers<DB: DrawingBackend>(
        &self,
        chart: &mut Chart<'_, DB>,
        trace: &[TraceSample],
        y_range: (f64, f64),
    ) -> DrawResult<DB> {
        let vertical = |d: f64| vec![(d, y_range.0), (d, y_range.1)];
        chart.draw_series(DashedLineSeries::new(
            vertical(0.0),
            6,
            5,
            REFERENCE.stroke_width(1),
        ))?;
        let (enters, leaves) = crosswalk_events(trace, self.roadway_width_m);
        for (d, color) in [(enters, ENTERS), (leaves, LEAVES)] {
            if let Some(d) = d {
                chart.draw_series(LineSeries::new(vertical(d), color.stroke_width(2)))?;
            }
        }
        Ok(())
    }

    fn draw_speed<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        label: &str,
        trace: &[TraceSample],
    ) -> DrawResult<DB> {
        let mut chart = self.chart(
            area,
            format!("{label}: speed"),
            self.speed_range,
            "speed (m/s)",
        )?;
        self.draw_markers(&mut chart, trace, self.speed_range)?;
        // One line per stretch in one mode, each joined to the next stretch's first sample.
        let mut start = 0;
        while start < trace.len() {
            let mode = trace[start].mode;
            let end = trace[start..]
                .iter()
                .position(|s| s.mode != mode)
                .map_or(trace.len(), |k| start + k);
            let stretch: Vec<(f64, f64)> = trace[start..(end + 1).min(trace.len())]
                .iter()
                .map(|s| (s.distance_to_stop_m, s.speed_mps))
                .collect();
            draw_trace_line(&mut chart, &stretch, mode_color(mode), 3)?;
            start = end;
        }
        Ok(())
    }

    fn draw_accel<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        label: &str,
        trace: &[TraceSample],
    ) -> DrawResult<DB> {
        let mut chart = self.chart(
            area,
            format!("{label}: acceleration"),
            self.accel_range,
            "acceleration (m/s²)",
        )?;
        self.draw_markers(&mut chart, trace, self.accel_range)?;
        let commanded: Vec<(f64, f64)> = trace
            .iter()
            .map(|s| (s.distance_to_stop_m, s.commanded_accel_mps2))
            .collect();
        let commanded = simplified(&chart, &commanded);
        chart.draw_series(DashedLineSeries::new(
            commanded,
            7,
            4,
            COMMANDED_ACCEL.stroke_width(2),
        ))?;
        let actual: Vec<(f64, f64)> = trace
            .iter()
            .map(|s| (s.distance_to_stop_m, s.actual_accel_mps2))
            .collect();
        draw_trace_line(&mut chart, &actual, ACTUAL_ACCEL, 2)?;
        Ok(())
    }
}

impl Figure for TrialsFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, 150 + 300 * self.trials.len() as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let body = draw_header(
            root,
            "Fig. 7. Trials: speed and acceleration against distance to the stopping point",
            "the vehicle drives left to right; vertical lines: the pedestrian starts to cross \
             (green) and leaves the road (black), the stopping point d = 0 (dashed)",
            &self.legend(),
        )?;
        let panels = body.split_evenly((self.trials.len(), 2));
        for ((label, trace), pair) in self.trials.iter().zip(panels.chunks(2)) {
            if let [speed, accel] = pair {
                self.draw_speed(speed, label, trace)?;
                self.draw_accel(accel, label, trace)?;
            }
        }
        Ok(())
    }
}

/// Draws the paper's Fig. 7 from traced trials, `(label, trace)` each (the label heads
/// the trial's row, e.g. "Trial 1 (4.0 s gap, right)"), into `out_dir` (created if
/// missing): `fig7_trials.{svg,png}`. Returns the paths written.
///
/// The pedestrian's entry into and exit from the crosswalk are found from its lateral
/// position on the experimental road (two lanes, [`Profile::Experimental`]), the road
/// the paper's trials ran on.
pub fn trials_figure(
    trials: &[(String, Vec<TraceSample>)],
    out_dir: &Path,
) -> Result<Vec<PathBuf>, FigureError> {
    if trials.is_empty() || trials.iter().all(|(_, trace)| trace.is_empty()) {
        return Err(FigureError::NoData {
            figure: "trials figure",
            what: "no trace samples",
        });
    }
    prepare(out_dir)?;
    let figure = TrialsFigure::new(trials, Profile::Experimental.road().roadway_width_m());
    write_svg_and_png(&figure, out_dir, "fig7_trials")
}
