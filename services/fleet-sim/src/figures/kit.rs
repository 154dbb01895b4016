//! The plotting kit every figure shares: the bundled font, the colours (Okabe-Ito, for
//! readers with colour-blindness), markers, legends, headers, meshes, and writing one
//! figure as both SVG and PNG.

use std::error::Error as StdError;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{register_font, FontStyle};

use crate::study::StudyCrossing;

use super::FigureError;

/// The family every text style uses; the bundled font is registered under it.
pub(super) const FONT_FAMILY: &str = "sans-serif";
pub(super) const FONT_FILE: &str = "assets/DejaVuSans.ttf";
pub(super) static FONT_BYTES: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// Registers the bundled font with plotters, once per process.
pub(super) fn ensure_font() -> Result<(), FigureError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let registered = *REGISTERED
        .get_or_init(|| register_font(FONT_FAMILY, FontStyle::Normal, FONT_BYTES).is_ok());
    if registered {
        Ok(())
    } else {
        Err(FigureError::Font)
    }
}

pub(super) fn font(size: f64) -> TextStyle<'static> {
    (FONT_FAMILY, size).into_font().color(&BLACK)
}

pub(super) type DrawResult<DB, T = ()> =
    Result<T, DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;
/// Per legend row, each entry's index and left edge, px.
pub(super) type LegendRows = Vec<Vec<(usize, i32)>>;
pub(super) type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A figure that can be drawn on any backend, so the SVG and the PNG are the same picture.
pub(super) trait Figure {
    /// Width and height, px.
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB>;
}

/// Writes `<stem>.svg` and `<stem>.png` in `out_dir`; returns both paths.
pub(super) fn write_svg_and_png(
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

pub(super) fn draw_error<E: StdError + Send + Sync + 'static>(
    path: &Path,
    err: DrawingAreaErrorKind<E>,
) -> FigureError {
    FigureError::Draw {
        path: path.to_owned(),
        source: Box::new(err),
    }
}

pub(super) fn prepare(out_dir: &Path) -> Result<(), FigureError> {
    ensure_font()?;
    std::fs::create_dir_all(out_dir).map_err(|source| FigureError::CreateDir {
        path: out_dir.to_owned(),
        source,
    })
}

// Okabe-Ito colours: told apart with the common colour-vision deficiencies.
pub(super) const BLUE_OI: RGBColor = RGBColor(0, 114, 178);
pub(super) const ORANGE_OI: RGBColor = RGBColor(230, 159, 0);
pub(super) const GREEN_OI: RGBColor = RGBColor(0, 158, 115);
pub(super) const PURPLE_OI: RGBColor = RGBColor(204, 121, 167);
pub(super) const SKY_OI: RGBColor = RGBColor(86, 180, 233);
pub(super) const VERMILION_OI: RGBColor = RGBColor(213, 94, 0);
pub(super) const GRID: RGBColor = RGBColor(225, 225, 225);
pub(super) const GRID_LIGHT: RGBColor = RGBColor(242, 242, 242);
pub(super) const REFERENCE: RGBColor = RGBColor(110, 110, 110);
pub(super) const COLLISION: RGBColor = RGBColor(220, 0, 0);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Marker {
    Circle,
    Triangle,
    Square,
}

/// How one method's crossings look in Fig. 4 and Fig. 5.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct MethodStyle {
    pub(super) name: String,
    pub(super) color: RGBColor,
    pub(super) marker: Marker,
}

/// Known methods keep their look from figure to figure; any other follows in name order.
pub(super) const KNOWN_METHODS: [(&str, RGBColor, Marker); 3] = [
    ("paper", BLUE_OI, Marker::Circle),
    ("guarded", ORANGE_OI, Marker::Triangle),
    ("pomdp", GREEN_OI, Marker::Square),
];
pub(super) const OTHER_METHODS: [(RGBColor, Marker); 3] = [
    (PURPLE_OI, Marker::Circle),
    (SKY_OI, Marker::Triangle),
    (VERMILION_OI, Marker::Square),
];

pub(super) fn method_styles(rows: &[StudyCrossing]) -> Vec<MethodStyle> {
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
pub(super) fn draw_marker<DB: DrawingBackend, X: Clone + 'static, Y: Clone + 'static, CT>(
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
pub(super) enum Swatch {
    Marker(Marker, RGBColor),
    Collision,
    Line(RGBColor, u32),
    Dashed(RGBColor),
    /// A filled square, for a heat map's colours.
    Block(RGBColor),
    Dot(RGBColor),
}

pub(super) const LEGEND_SWATCH_W: i32 = 30;
pub(super) const LEGEND_GAP_AFTER_SWATCH: i32 = 8;
pub(super) const LEGEND_GAP_BETWEEN: i32 = 34;
pub(super) const LEGEND_TOP: i32 = 90;
pub(super) const LEGEND_ROW_H: i32 = 30;

pub(super) fn legend_font() -> TextStyle<'static> {
    font(19.0).pos(Pos::new(HPos::Left, VPos::Center))
}

/// The legend's entries laid out in centred rows no wider than `area`: per row, each
/// entry's index and left edge.
pub(super) fn legend_layout<DB: DrawingBackend>(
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

pub(super) fn legend_height(rows: &[Vec<(usize, i32)>]) -> i32 {
    LEGEND_TOP + LEGEND_ROW_H * rows.len() as i32 - LEGEND_ROW_H / 2 + 16
}

/// Draws `entries` where [`legend_layout`] put them.
pub(super) fn draw_legend<DB: DrawingBackend>(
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
pub(super) fn draw_header<DB: DrawingBackend>(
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
pub(super) fn draw_heading<DB: DrawingBackend>(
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
pub(super) fn draw_mesh<DB: DrawingBackend>(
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
pub(super) fn tick_label(value: &f64) -> String {
    let text = format!("{value:.2}");
    let text = text.trim_end_matches('0').trim_end_matches('.');
    if text == "-0" {
        "0".to_owned()
    } else {
        text.to_owned()
    }
}

/// `lo..hi` with some headroom, never empty.
pub(super) fn padded_range(
    values: impl Iterator<Item = f64>,
    floor: f64,
    at_least: f64,
) -> (f64, f64) {
    let (mut lo, mut hi) = (floor, at_least);
    for value in values.filter(|v| v.is_finite()) {
        lo = lo.min(value);
        hi = hi.max(value);
    }
    let pad = 0.06 * (hi - lo);
    (if lo < floor { lo - pad } else { lo }, hi + pad.max(1e-3))
}
