//! What the commands that drive a controller on the bus share: joining the bus, finding
//! the controller, and a progress bar on a terminal.

use std::io::IsTerminal;

use indicatif::{ProgressBar, ProgressStyle};
use zenoh::Session;

use super::CliError;
use crate::bus::{controller_info, find_controllers, BusError, BusOptions, ControllerInfo};

/// The session, and the first controller found on it (waiting for one as the options
/// say) with what it says about itself.
pub(super) fn connect(bus: &BusOptions) -> Result<(Session, ControllerInfo), CliError> {
    let session = crate::bus::open(bus)?;
    let instances = find_controllers(&session, bus)?;
    let first = instances.first().ok_or_else(|| BusError::NoController {
        selector: bus.keys.controllers(),
        waited: bus.controller_wait,
    })?;
    let info = controller_info(&session, &bus.keys, first)?;
    Ok((session, info))
}

/// A progress bar on a terminal; hidden otherwise, so logs stay clean.
pub(super) fn progress_bar(length: u64, unit: &str) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(length);
    let template =
        format!("{{msg}} [{{bar:40}}] {{pos}}/{{len}} {unit} ({{elapsed}}, eta {{eta}})");
    if let Ok(style) = ProgressStyle::with_template(&template) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}
