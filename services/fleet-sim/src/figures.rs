//! The paper's figures, drawn from the simulator's own records, each as SVG and PNG:
//!
//! - Fig. 4 and Fig. 5 ([`study_figures`]): every crossing of the Monte Carlo study
//!   against the gap its pedestrian accepted: (a, b) the closest the vehicle came to the
//!   pedestrian, (c, d) its average speed, (e, f) its peak |acceleration|, lane A on the
//!   left and lane B on the right; Fig. 4 for pedestrians entering on the vehicle's side
//!   of the road, Fig. 5 for the opposite side. One colour and marker per method.
//! - The safety envelope's heat maps ([`envelope_figures`]).
//! - Fig. 7 ([`trials_figure`]): the six experimental trials, speed and acceleration
//!   against the distance to the stopping point, with the instants the pedestrian enters
//!   (green) and leaves (black) the crosswalk.
//!
//! Text is drawn by plotters' pure-Rust `ab_glyph` engine from DejaVu Sans compiled into
//! the binary (`assets/DejaVuSans.ttf`, licence beside it), never from system fonts, so a
//! PNG reads the same on a machine with no fonts and no fontconfig (CI's). An SVG names
//! the family `sans-serif` and leaves the glyphs to its viewer.

use std::error::Error as StdError;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{register_font, FontStyle};

use crosswalk_law::{ControllerParams, Mode};

use crate::scenario::{Profile, Side};
use crate::study::StudyCrossing;
use crate::trial::{TraceSample, TrialOutcome};

mod envelope;
pub use envelope::envelope_figures;

/// What went wrong drawing a figure; every variant names the file or input concerned.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    #[error("{figure}: nothing to draw ({what})")]
    NoData {
        figure: &'static str,
        what: &'static str,
    },
    #[error("creating the figure directory {}: {source}", .path.display())]
    CreateDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("the bundled font {FONT_FILE} could not be loaded")]
    Font,
    #[error("drawing {}: {source}", .path.display())]
    Draw {
        path: PathBuf,
        #[source]
        source: Box<dyn StdError + Send + Sync>,
    },
}

/// The family every text style uses; the bundled font is registered under it.
const FONT_FAMILY: &str = "sans-serif";
const FONT_FILE: &str = "assets/DejaVuSans.ttf";
static FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Registers the bundled font with plotters, once per process.
fn ensure_font() -> Result<(), FigureError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let registered = *REGISTERED
        .get_or_init(|| register_font(FONT_FAMILY, FontStyle::Normal, FONT_BYTES).is_ok());
    if registered {
        Ok(())
    } else {
        Err(FigureError::Font)
    }
}

fn font(size: f64) -> TextStyle<'static> {
    (FONT_FAMILY, size).into_font().color(&BLACK)
}

type DrawResult<DB, T = ()> = Result<T, DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;
/// Per legend row, each entry's index and left edge, px.
type LegendRows = Vec<Vec<(usize, i32)>>;
type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A figure that can be drawn on any backend, so the SVG and the PNG are the same picture.
trait Figure {
    /// Width and height, px.
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB>;
}

/// Writes `<stem>.svg` and `<stem>.png` in `out_dir`; returns both paths.
fn write_svg_and_png(
    figure: &impl Figure,
    out_dir: &Path,
    stem: &str,
) -> Result<Vec<PathBuf>, FigureError> {
    let svg_path = out_dir.join(format!("{stem}.svg"));
    {
        let root = SVGBackend::new(&svg_path, figure.size()).into_drawing_area();
        figure
            .draw(&root)
            .and_then(|()| root.present())
            .map_err(|err| draw_error(&svg_path, err))?;
    }
    let png_path = out_dir.join(format!("{stem}.png"));
    {
        let root = BitMapBackend::new(&png_path, figure.size()).into_drawing_area();
        figure
            .draw(&root)
            .and_then(|()| root.present())
            .map_err(|err| draw_error(&png_path, err))?;
    }
    Ok(vec![svg_path, png_path])
}

fn draw_error<E: StdError + Send + Sync + 'static>(
    path: &Path,
    err: DrawingAreaErrorKind<E>,
) -> FigureError {
    FigureError::Draw {
        path: path.to_owned(),
        source: Box::new(err),
    }
}

fn prepare(out_dir: &Path) -> Result<(), FigureError> {
    ensure_font()?;
    std::fs::create_dir_all(out_dir).map_err(|source| FigureError::CreateDir {
        path: out_dir.to_owned(),
        source,
    })
}

// Okabe-Ito colours: told apart with the common colour-vision deficiencies.
const BLUE_OI: RGBColor = RGBColor(0, 114, 178);
const ORANGE_OI: RGBColor = RGBColor(230, 159, 0);
const GREEN_OI: RGBColor = RGBColor(0, 158, 115);
const PURPLE_OI: RGBColor = RGBColor(204, 121, 167);
const SKY_OI: RGBColor = RGBColor(86, 180, 233);
const VERMILION_OI: RGBColor = RGBColor(213, 94, 0);
const GRID: RGBColor = RGBColor(225, 225, 225);
const GRID_LIGHT: RGBColor = RGBColor(242, 242, 242);
const REFERENCE: RGBColor = RGBColor(110, 110, 110);
const COLLISION: RGBColor = RGBColor(220, 0, 0);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Marker {
    Circle,
    Triangle,
    Square,
}

/// How one method's crossings look in Fig. 4 and Fig. 5.
#[derive(Debug, Clone, PartialEq)]
struct MethodStyle {
    name: String,
    color: RGBColor,
    marker: Marker,
}

/// Known methods keep their look from figure to figure; any other follows in name order.
const KNOWN_METHODS: [(&str, RGBColor, Marker); 3] = [
    ("paper", BLUE_OI, Marker::Circle),
    ("guarded", ORANGE_OI, Marker::Triangle),
    ("pomdp", GREEN_OI, Marker::Square),
];
const OTHER_METHODS: [(RGBColor, Marker); 3] = [
    (PURPLE_OI, Marker::Circle),
    (SKY_OI, Marker::Triangle),
    (VERMILION_OI, Marker::Square),
];

fn method_styles(rows: &[StudyCrossing]) -> Vec<MethodStyle> {
    let mut names: Vec<&str> = rows.iter().map(|row| row.method.as_str()).collect();
    names.sort_unstable();
    names.dedup();
    let mut styles: Vec<MethodStyle> = KNOWN_METHODS
        .iter()
        .filter(|(name, _, _)| names.contains(name))
        .map(|&(name, color, marker)| MethodStyle {
            name: name.to_owned(),
            color,
            marker,
        })
        .collect();
    let others = names
        .iter()
        .filter(|name| !KNOWN_METHODS.iter().any(|(known, _, _)| known == *name));
    for (k, name) in others.enumerate() {
        let (color, marker) = OTHER_METHODS[k % OTHER_METHODS.len()];
        styles.push(MethodStyle {
            name: (*name).to_owned(),
            color,
            marker,
        });
    }
    styles
}

/// Draws one hollow marker at `at`, in whatever coordinates `area` uses. The circle is
/// the largest and the square the smallest, so where methods agree on a crossing their
/// markers nest instead of hiding one another.
fn draw_marker<DB: DrawingBackend, X: Clone + 'static, Y: Clone + 'static, CT>(
    area: &DrawingArea<DB, CT>,
    at: (X, Y),
    marker: Marker,
    style: ShapeStyle,
) -> DrawResult<DB>
where
    CT: CoordTranslate<From = (X, Y)>,
{
    match marker {
        Marker::Circle => area.draw(&Circle::new(at, 6, style)),
        Marker::Triangle => area.draw(&TriangleMarker::new(at, 5, style)),
        Marker::Square => {
            area.draw(&(EmptyElement::at(at) + Rectangle::new([(-2, -2), (2, 2)], style)))
        }
    }
}

/// One legend entry: a swatch and its text.
enum Swatch {
    Marker(Marker, RGBColor),
    Collision,
    Line(RGBColor, u32),
    Dashed(RGBColor),
    /// A filled square, for a heat map's colours.
    Block(RGBColor),
    Dot(RGBColor),
}

const LEGEND_SWATCH_W: i32 = 30;
const LEGEND_GAP_AFTER_SWATCH: i32 = 8;
const LEGEND_GAP_BETWEEN: i32 = 34;
const LEGEND_TOP: i32 = 90;
const LEGEND_ROW_H: i32 = 30;

fn legend_font() -> TextStyle<'static> {
    font(19.0).pos(Pos::new(HPos::Left, VPos::Center))
}

/// The legend's entries laid out in centred rows no wider than `area`: per row, each
/// entry's index and left edge.
fn legend_layout<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(Swatch, String)],
) -> DrawResult<DB, LegendRows> {
    let available = area.dim_in_pixel().0 as i32 - 40;
    let style = legend_font();
    let mut rows: LegendRows = Vec::new();
    let mut row: Vec<(usize, i32)> = Vec::new();
    let mut row_w = 0;
    let mut widths = Vec::with_capacity(entries.len());
    for (k, (_, text)) in entries.iter().enumerate() {
        let w = LEGEND_SWATCH_W
            + LEGEND_GAP_AFTER_SWATCH
            + area.estimate_text_size(text, &style)?.0 as i32;
        widths.push(w);
        let needed = if row.is_empty() {
            w
        } else {
            row_w + LEGEND_GAP_BETWEEN + w
        };
        if !row.is_empty() && needed > available {
            rows.push(std::mem::take(&mut row));
            row_w = w;
        } else {
            row_w = needed;
        }
        row.push((k, 0));
    }
    if !row.is_empty() {
        rows.push(row);
    }
    let width = area.dim_in_pixel().0 as i32;
    for row in &mut rows {
        let total: i32 = row.iter().map(|&(k, _)| widths[k]).sum::<i32>()
            + LEGEND_GAP_BETWEEN * (row.len() as i32 - 1);
        let mut x = ((width - total) / 2).max(4);
        for (k, left) in row.iter_mut() {
            *left = x;
            x += widths[*k] + LEGEND_GAP_BETWEEN;
        }
    }
    Ok(rows)
}

fn legend_height(rows: &[Vec<(usize, i32)>]) -> i32 {
    LEGEND_TOP + LEGEND_ROW_H * rows.len() as i32 - LEGEND_ROW_H / 2 + 16
}

/// Draws `entries` where [`legend_layout`] put them.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(Swatch, String)],
    rows: &[Vec<(usize, i32)>],
) -> DrawResult<DB> {
    let style = legend_font();
    for (r, row) in rows.iter().enumerate() {
        let y = LEGEND_TOP + LEGEND_ROW_H * r as i32;
        for &(k, x) in row {
            let (swatch, text) = &entries[k];
            let centre = (x + LEGEND_SWATCH_W / 2, y);
            let line = vec![(x, y), (x + LEGEND_SWATCH_W, y)];
            match *swatch {
                Swatch::Marker(marker, color) => {
                    draw_marker(area, centre, marker, color.stroke_width(2))?
                }
                Swatch::Collision => {
                    area.draw(&Cross::new(centre, 5, COLLISION.stroke_width(2)))?
                }
                Swatch::Line(color, width) => {
                    area.draw(&PathElement::new(line, color.stroke_width(width)))?
                }
                Swatch::Dashed(color) => {
                    area.draw(&DashedPathElement::new(line, 7, 4, color.stroke_width(2)))?
                }
                Swatch::Block(color) => area.draw(&Rectangle::new(
                    [(x + 6, y - 9), (x + LEGEND_SWATCH_W - 6, y + 9)],
                    color.filled(),
                ))?,
                Swatch::Dot(color) => area.draw(&Circle::new(centre, 3, color.filled()))?,
            }
            area.draw_text(
                text,
                &style,
                (x + LEGEND_SWATCH_W + LEGEND_GAP_AFTER_SWATCH, y),
            )?;
        }
    }
    Ok(())
}

/// Splits `root` into the heading (title, description, legend) and the panels' area.
fn draw_header<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    description: &str,
    legend: &[(Swatch, String)],
) -> DrawResult<DB, DrawingArea<DB, Shift>> {
    let rows = legend_layout(root, legend)?;
    let (header, body) = root.split_vertically(legend_height(&rows));
    draw_heading(&header, title, description)?;
    draw_legend(&header, legend, &rows)?;
    Ok(body)
}

/// Draws the figure's title and one-line description, centred at the top of `area`.
fn draw_heading<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    description: &str,
) -> DrawResult<DB> {
    let (width, _) = area.dim_in_pixel();
    let centre = width as i32 / 2;
    area.draw_text(
        title,
        &font(27.0).pos(Pos::new(HPos::Center, VPos::Top)),
        (centre, 12),
    )?;
    area.draw_text(
        description,
        &font(18.0)
            .color(&REFERENCE)
            .pos(Pos::new(HPos::Center, VPos::Top)),
        (centre, 46),
    )
}

/// The panel's mesh: light grid, labelled axes.
fn draw_mesh<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    x_desc: &str,
    y_desc: &str,
) -> DrawResult<DB> {
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(font(15.0))
        .axis_desc_style(font(17.0))
        .bold_line_style(GRID)
        .light_line_style(GRID_LIGHT)
        .x_labels(11)
        .y_labels(7)
        .x_label_formatter(&tick_label)
        .y_label_formatter(&tick_label)
        .draw()
}

/// `2`, `2.5`, `-10`: no trailing zeros.
fn tick_label(value: &f64) -> String {
    let text = format!("{value:.2}");
    let text = text.trim_end_matches('0').trim_end_matches('.');
    if text == "-0" {
        "0".to_owned()
    } else {
        text.to_owned()
    }
}

/// `lo..hi` with some headroom, never empty.
fn padded_range(values: impl Iterator<Item = f64>, floor: f64, at_least: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (floor, at_least);
    for value in values.filter(|v| v.is_finite()) {
        lo = lo.min(value);
        hi = hi.max(value);
    }
    let pad = 0.06 * (hi - lo);
    (if lo < floor { lo - pad } else { lo }, hi + pad.max(1e-3))
}

// ---------------------------------------------------------------------------------
// Fig. 4 and Fig. 5: the study.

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

// ---------------------------------------------------------------------------------
// Fig. 7: the experimental trials.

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
fn crosswalk_events(trace: &[TraceSample], roadway_width_m: f64) -> (Option<f64>, Option<f64>) {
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

#[cfg(test)]
mod tests {
    use super::*;

    use crosswalk_law::DecisionProfile;

    use crate::paper_trials::{experiment_rule, replay_all};
    use crate::study::run_study;

    fn scratch_dir(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("crosswalk-figures-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    /// Width and height from a PNG's signature and IHDR chunk.
    fn png_size(bytes: &[u8]) -> Option<(u32, u32)> {
        const SIGNATURE: &[u8] = b"\x89PNG\r\n\x1a\n";
        if bytes.len() < 24 || &bytes[..8] != SIGNATURE || &bytes[12..16] != b"IHDR" {
            return None;
        }
        let be = |at: usize| {
            u32::from_be_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
        };
        Some((be(16), be(20)))
    }

    /// Balanced tags, one `<svg>` root: enough to catch a truncated or garbled file.
    fn assert_well_formed_svg(text: &str, path: &Path) {
        assert!(
            text.trim_start().starts_with("<svg"),
            "{}: no <svg> root",
            path.display()
        );
        assert!(
            text.trim_end().ends_with("</svg>"),
            "{}: not closed",
            path.display()
        );
        let mut open: Vec<&str> = Vec::new();
        let mut rest = text;
        while let Some(at) = rest.find('<') {
            let end = rest[at..]
                .find('>')
                .map(|k| at + k)
                .unwrap_or_else(|| panic!("{}: unterminated tag", path.display()));
            let tag = &rest[at + 1..end];
            let name = tag
                .trim_start_matches('/')
                .split(|c: char| c.is_whitespace() || c == '/')
                .next()
                .unwrap_or_default();
            if tag.starts_with('/') {
                assert_eq!(
                    open.pop(),
                    Some(name),
                    "{}: mismatched </{name}>",
                    path.display()
                );
            } else if !tag.ends_with('/') && !tag.starts_with('?') && !tag.starts_with('!') {
                open.push(name);
            }
            rest = &rest[end + 1..];
        }
        assert!(open.is_empty(), "{}: unclosed {open:?}", path.display());
    }

    fn check_files(written: &[PathBuf], expected_size: (u32, u32), texts: &[&str]) {
        for path in written {
            let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            match path.extension().and_then(|e| e.to_str()) {
                Some("svg") => {
                    let text = String::from_utf8(bytes).expect("SVG is UTF-8");
                    assert_well_formed_svg(&text, path);
                    for needle in texts {
                        assert!(text.contains(needle), "{}: no {needle:?}", path.display());
                    }
                }
                Some("png") => {
                    assert_eq!(png_size(&bytes), Some(expected_size), "{}", path.display());
                }
                other => panic!("unexpected file type {other:?}"),
            }
        }
    }

    /// The PNG's text comes from the bundled font, not from the machine's.
    #[test]
    fn bitmap_text_is_drawn_with_the_bundled_font() {
        ensure_font().expect("bundled font");
        let (width, height) = (240_u32, 40_u32);
        let mut pixels = vec![255_u8; (width * height * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut pixels, (width, height)).into_drawing_area();
            root.draw_text("accepted gap (s)", &font(20.0), (4, 8))
                .expect("text");
            root.present().expect("present");
        }
        let dark = pixels.chunks(3).filter(|px| px[0] < 128).count();
        assert!(dark > 150, "only {dark} dark pixels: no text drawn");
    }

    #[test]
    fn study_figures_show_every_method_with_labelled_axes() {
        let rule = experiment_rule();
        let mut rows = run_study(64, DecisionProfile::Guarded, rule, 7, 1).expect("study");
        rows.extend(run_study(64, DecisionProfile::Paper, rule, 7, 1).expect("study"));
        let dir = scratch_dir("study");
        let written = study_figures(&rows, &dir).expect("figures");
        let names: Vec<String> = written
            .iter()
            .filter_map(|p| p.file_name()?.to_str().map(str::to_owned))
            .collect();
        assert_eq!(
            names,
            [
                "fig4_study_same_side.svg",
                "fig4_study_same_side.png",
                "fig5_study_opposite_side.svg",
                "fig5_study_opposite_side.png",
            ]
        );
        check_files(
            &written,
            (1400, 1460),
            &[
                "accepted gap (s)",
                "minimum distance (m)",
                "average speed (m/s)",
                "peak |acceleration| (m/s²)",
                "(a) Lane A",
                "(f) Lane B",
                "paper (",
                "guarded (",
                "collision",
            ],
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_unknown_method_gets_its_own_style() {
        let styles = method_styles(&[]);
        assert!(styles.is_empty());
        let rows = run_study(4, DecisionProfile::Paper, experiment_rule(), 1, 1).expect("study");
        let styles = method_styles(&rows);
        assert_eq!(styles.len(), 1);
        assert_eq!(styles[0].name, "paper");
    }

    #[test]
    fn study_figures_reject_an_empty_study() {
        let err = study_figures(&[], &scratch_dir("empty")).expect_err("nothing to draw");
        assert!(err.to_string().contains("nothing to draw"), "{err}");
    }

    #[test]
    fn trials_figure_draws_the_six_trials() {
        let trials: Vec<(String, Vec<TraceSample>)> = replay_all()
            .into_iter()
            .map(|result| {
                let side = match result.side {
                    Side::Same => "right",
                    Side::Opposite => "left",
                };
                let label = format!("Trial {} ({:.1} s gap, {side})", result.trial, result.gap_s);
                (label, result.trace)
            })
            .collect();
        let dir = scratch_dir("trials");
        let written = trials_figure(&trials, &dir).expect("figure");
        assert_eq!(written.len(), 2);
        check_files(
            &written,
            (1400, 150 + 300 * 6),
            &[
                "distance to the stopping point d (m)",
                "speed (m/s)",
                "acceleration (m/s²)",
                "Trial 1 (4.0 s gap, right): speed",
                "Trial 6 (1.0 s gap, left): acceleration",
                "pedestrian starts to cross",
            ],
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn crosswalk_events_follow_the_pedestrian() {
        let sample = |d: f64, y: f64| TraceSample {
            time_s: 0.0,
            distance_to_stop_m: d,
            speed_mps: 1.0,
            commanded_accel_mps2: 0.0,
            actual_accel_mps2: 0.0,
            mode: Mode::Driving,
            pedestrian_lateral_position_m: y,
        };
        // From the far curb (opposite side): waits at y = 8, steps off, is on the road
        // below y = 7, leaves it below 0.
        let trace = [
            sample(40.0, 8.0),
            sample(30.0, 8.0),
            sample(20.0, 7.5),
            sample(10.0, 3.0),
            sample(0.0, -0.5),
            sample(-5.0, -1.0),
        ];
        assert_eq!(crosswalk_events(&trace, 7.0), (Some(30.0), Some(0.0)));
        assert_eq!(crosswalk_events(&trace[..4], 7.0), (Some(30.0), None));
        assert_eq!(crosswalk_events(&trace[..2], 7.0), (None, None));
        assert_eq!(crosswalk_events(&[], 7.0), (None, None));
    }
}
