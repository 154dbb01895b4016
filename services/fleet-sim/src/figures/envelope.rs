//! The safety envelope's heat maps: per decision profile, accepted gap against speed
//! limit, one panel per road, lane and side, each grid square coloured by the closest
//! the profile came to the pedestrian over every actuation delay of the grid, red where
//! it made contact although an escape existed, black where it made contact and none
//! did; a grey dot marks squares where, for some delay, no escape existed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use crosswalk_law::DecisionProfile;

use super::kit::{
    draw_header, draw_mesh, font, prepare, write_svg_and_png, DrawResult, Figure, Swatch, COLLISION,
};
use super::FigureError;
use crate::envelope::CellResult;
use crate::scenario::{lane_name, Side};

/// Margins at or above this are drawn in the scale's lightest colour, m.
const SCALE_TOP_M: f64 = 5.0;
/// Viridis at 0, 0.5 and 1: dark for a close pass, light for a wide one.
const SCALE: [(f64, (f64, f64, f64)); 3] = [
    (0.0, (68.0, 1.0, 84.0)),
    (0.5, (33.0, 145.0, 140.0)),
    (1.0, (253.0, 231.0, 37.0)),
];
const UNAVOIDABLE_DOT: RGBColor = RGBColor(150, 150, 150);

fn scale_color(margin_m: f64) -> RGBColor {
    let u = (margin_m / SCALE_TOP_M).clamp(0.0, 1.0);
    let k = usize::from(u > SCALE[1].0);
    let (u0, c0) = SCALE[k];
    let (u1, c1) = SCALE[k + 1];
    let f = (u - u0) / (u1 - u0);
    let mix = |a: f64, b: f64| (a + (b - a) * f).round() as u8;
    RGBColor(mix(c0.0, c1.0), mix(c0.1, c1.1), mix(c0.2, c1.2))
}

/// One grid square: the cells of every delay at this gap and speed.
#[derive(Debug, Clone, Copy, Default)]
struct Square {
    min_distance_m: f64,
    contact_where_avoidable: bool,
    contact_where_unavoidable: bool,
    some_delay_unavoidable: bool,
}

/// (lane count, ego lane) and side.
type Panel = ((u8, u8), Side);
/// A panel's squares by (gap, speed) key.
type Squares = BTreeMap<(u64, u64), Square>;

struct EnvelopeFigure {
    decision: DecisionProfile,
    panels: Vec<(Panel, Squares)>,
    gap_step_s: f64,
    speed_step_mps: f64,
    delays: String,
    counts: (usize, usize),
}

/// Gaps and speeds are grid values: keyed in millionths so they sort and compare.
fn key(value: f64) -> u64 {
    (value * 1e6).round() as u64
}

fn smallest_step(values: impl Iterator<Item = f64>) -> f64 {
    let mut sorted: Vec<f64> = values.collect();
    sorted.sort_by(f64::total_cmp);
    sorted.dedup();
    sorted
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(f64::INFINITY, f64::min)
        .min(1.0)
}

impl EnvelopeFigure {
    fn new(results: &[CellResult], decision: DecisionProfile) -> EnvelopeFigure {
        let mut panels: Vec<(Panel, Squares)> = Vec::new();
        let mut counts = (0, 0);
        let mut delays: Vec<f64> = Vec::new();
        for result in results {
            let Some(run) = result.run(decision) else {
                continue;
            };
            let c = &result.cell;
            if !delays.contains(&c.delay_s) {
                delays.push(c.delay_s);
            }
            let panel = ((c.lanes, c.lane), c.side);
            let index = match panels.iter().position(|(p, _)| *p == panel) {
                Some(i) => i,
                None => {
                    panels.push((panel, BTreeMap::new()));
                    panels.len() - 1
                }
            };
            let square = panels[index]
                .1
                .entry((key(c.gap_s), key(c.speed_limit_mps)))
                .or_insert(Square {
                    min_distance_m: f64::INFINITY,
                    ..Square::default()
                });
            square.min_distance_m = square.min_distance_m.min(run.min_distance_m);
            square.some_delay_unavoidable |= !result.avoidable;
            if run.contact {
                if result.avoidable {
                    square.contact_where_avoidable = true;
                    counts.0 += 1;
                } else {
                    square.contact_where_unavoidable = true;
                    counts.1 += 1;
                }
            }
        }
        // Four lanes before two, lane A before B, same side before opposite.
        panels.sort_by_key(|(((lanes, lane), side), _)| {
            (std::cmp::Reverse(*lanes), *lane, *side == Side::Opposite)
        });
        delays.sort_by(f64::total_cmp);
        let delays = match (delays.first(), delays.last()) {
            (Some(lo), Some(hi)) if delays.len() > 1 => {
                format!("{} delays from {lo} to {hi} s", delays.len())
            }
            (Some(only), _) => format!("delay {only} s"),
            _ => String::new(),
        };
        EnvelopeFigure {
            decision,
            gap_step_s: smallest_step(results.iter().map(|r| r.cell.gap_s)),
            speed_step_mps: smallest_step(results.iter().map(|r| r.cell.speed_limit_mps)),
            panels,
            delays,
            counts,
        }
    }

    fn draw_panel<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        letter: char,
        panel: &Panel,
        squares: &Squares,
    ) -> DrawResult<DB> {
        let ((lanes, lane), side) = *panel;
        let (half_gap, half_speed) = (self.gap_step_s / 2.0, self.speed_step_mps / 2.0);
        let unkey = |k: u64| k as f64 / 1e6;
        let gap_hi = squares.keys().map(|k| unkey(k.0)).fold(0.0, f64::max) + half_gap;
        let (speed_lo, speed_hi) = squares
            .keys()
            .map(|k| unkey(k.1))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), s| {
                (lo.min(s), hi.max(s))
            });
        let caption = format!(
            "({letter}) {lanes} lanes, lane {}, pedestrian from the {} side",
            lane_name(lane),
            side.as_str()
        );
        let mut chart = ChartBuilder::on(area)
            .caption(caption, font(19.0))
            .margin(12)
            .x_label_area_size(48)
            .y_label_area_size(62)
            .build_cartesian_2d(
                -half_gap..gap_hi,
                (speed_lo - half_speed)..(speed_hi + half_speed),
            )?;
        draw_mesh(&mut chart, "accepted gap (s)", "speed limit (m/s)")?;
        chart.draw_series(squares.iter().map(|(k, square)| {
            let (gap, speed) = (unkey(k.0), unkey(k.1));
            let color = if square.contact_where_avoidable {
                COLLISION
            } else if square.contact_where_unavoidable {
                BLACK
            } else {
                scale_color(square.min_distance_m)
            };
            Rectangle::new(
                [
                    (gap - half_gap, speed - half_speed),
                    (gap + half_gap, speed + half_speed),
                ],
                color.filled(),
            )
        }))?;
        chart.draw_series(
            squares
                .iter()
                .filter(|(_, square)| square.some_delay_unavoidable)
                .map(|(k, _)| Circle::new((unkey(k.0), unkey(k.1)), 1, UNAVOIDABLE_DOT.filled())),
        )?;
        Ok(())
    }
}

impl Figure for EnvelopeFigure {
    fn size(&self) -> (u32, u32) {
        let rows = self.panels.len().div_ceil(2) as u32;
        (1400, 200 + 420 * rows.max(1))
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let mut legend: Vec<(Swatch, String)> = [0.0, 1.0, 2.5, SCALE_TOP_M]
            .iter()
            .map(|&m| {
                let text = if m >= SCALE_TOP_M {
                    format!("closest ≥ {m} m")
                } else {
                    format!("{m} m")
                };
                (Swatch::Block(scale_color(m)), text)
            })
            .collect();
        legend.push((
            Swatch::Block(COLLISION),
            format!("contact where avoidable ({})", self.counts.0),
        ));
        legend.push((
            Swatch::Block(BLACK),
            format!("contact where unavoidable ({})", self.counts.1),
        ));
        legend.push((
            Swatch::Dot(UNAVOIDABLE_DOT),
            "no escape for some delay".to_owned(),
        ));
        let title = format!(
            "Safety envelope, {} profile: closest approach to the pedestrian",
            self.decision.as_str()
        );
        let description = format!(
            "each square: the worst of {} (simulation table otherwise)",
            self.delays
        );
        let body = draw_header(root, &title, &description, &legend)?;
        let rows = self.panels.len().div_ceil(2).max(1);
        let areas = body.split_evenly((rows, 2));
        for (k, ((panel, squares), area)) in self.panels.iter().zip(areas.iter()).enumerate() {
            self.draw_panel(area, char::from(b'a' + k as u8), panel, squares)?;
        }
        Ok(())
    }
}

/// Draws `envelope_<profile>.{svg,png}` in `out_dir` for every profile in `results`.
pub fn envelope_figures(
    results: &[CellResult],
    out_dir: &Path,
) -> Result<Vec<PathBuf>, FigureError> {
    let mut decisions: Vec<DecisionProfile> = results
        .iter()
        .flat_map(|r| r.runs.iter().map(|run| run.decision))
        .collect();
    decisions.sort_by_key(|d| d.as_str());
    decisions.dedup();
    if decisions.is_empty() {
        return Err(FigureError::NoData {
            figure: "envelope heat maps",
            what: "no profile runs",
        });
    }
    prepare(out_dir)?;
    let mut written = Vec::new();
    for decision in decisions {
        let figure = EnvelopeFigure::new(results, decision);
        let stem = format!("envelope_{}", decision.as_str());
        written.extend(write_svg_and_png(&figure, out_dir, &stem)?);
    }
    Ok(written)
}
