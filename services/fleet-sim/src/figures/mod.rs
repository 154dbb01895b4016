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
use std::path::PathBuf;

mod envelope;
mod kit;
mod study;
mod trials;

pub use envelope::envelope_figures;
pub use study::study_figures;
pub use trials::trials_figure;

use kit::FONT_FILE;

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

#[cfg(test)]
mod tests {
    use std::path::Path;

    use plotters::prelude::*;

    use super::kit::*;
    use super::trials::crosswalk_events;
    use super::*;

    use crosswalk_law::{DecisionProfile, Mode};

    use crate::paper_trials::{experiment_rule, replay_all};
    use crate::scenario::Side;
    use crate::study::run_study;
    use crate::trial::TraceSample;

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
