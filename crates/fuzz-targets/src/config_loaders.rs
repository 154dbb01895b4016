//! The `config_loaders` target: the files and flags an operator hands the service.

use std::sync::OnceLock;

use clap::FromArgMatches;

use crosswalk_controller::http::Tokens;
use crosswalk_law::policy::pomdp::{PedestrianRates, PomdpModel, QTable};

use crate::checks::*;
use crate::input::Input;

pub(crate) fn pomdp_model() -> &'static Option<PomdpModel> {
    static MODEL: OnceLock<Option<PomdpModel>> = OnceLock::new();
    MODEL.get_or_init(|| {
        let rates = PedestrianRates::shipped().ok()?;
        PomdpModel::new(&preset_params(0), &rates).ok()
    })
}

/// The files and flags an operator hands the service: a parameter file, a token file,
/// a pedestrian-rates file, a cached Q-table, and `serve`'s command line (with the Zenoh
/// configuration it builds). Each either loads or is refused with an error; what loads
/// is valid.
///
/// Input: a selector byte, then the file (or NUL-separated arguments).
pub fn config_loaders(data: &[u8]) {
    let mut input = Input::new(data);
    let selector = input.u8() % 5;
    let contents = input.rest();
    match selector {
        0 => {
            let Ok(text) = std::str::from_utf8(contents) else {
                return;
            };
            if let Ok(params) = crosswalk_controller::cli::params_from_json(text) {
                assert!(params.validate().is_ok(), "loaded invalid params");
            }
        }
        1 => {
            let Ok(text) = std::str::from_utf8(contents) else {
                return;
            };
            if let Ok(tokens) = Tokens::parse(text) {
                assert_eq!(tokens.names().count(), tokens.len());
            }
        }
        2 => {
            let Ok(text) = std::str::from_utf8(contents) else {
                return;
            };
            if let Ok(rates) = PedestrianRates::from_json(text) {
                assert!(rates.validate().is_ok());
            }
        }
        3 => {
            if let Some(model) = pomdp_model() {
                if let Ok(table) = QTable::from_bytes(contents, model) {
                    assert_eq!(
                        QTable::from_bytes(&table.to_bytes(), model).ok().as_ref(),
                        Some(&table),
                        "a loaded Q-table does not survive its own round trip"
                    );
                }
            }
        }
        _ => {
            let mut argv = vec!["crosswalk-controller".to_owned(), "serve".to_owned()];
            argv.extend(
                contents
                    .split(|b| *b == 0)
                    .take(32)
                    .map(|arg| String::from_utf8_lossy(arg).into_owned()),
            );
            // Flags naming files are left out: a fuzzer would have the loader read
            // /dev/zero. The files themselves are the other selectors' inputs.
            if argv
                .iter()
                .any(|arg| arg.contains("-file") || arg.contains("zenoh-config"))
            {
                return;
            }
            let Ok(matches) = crosswalk_controller::cli::command().try_get_matches_from(argv)
            else {
                return;
            };
            let Some(("serve", serve)) = matches.subcommand() else {
                return;
            };
            let Ok(args) = crosswalk_controller::config::ServeArgs::from_arg_matches(serve) else {
                return;
            };
            if let Ok(config) = args.validate() {
                let _ = crosswalk_bus::zenoh_config(&config.zenoh);
            }
        }
    }
}
