//! The shipped right-of-way table: one row per US state and DC, researched from statute
//! texts (see `data/README.md` for sources and caveats), mapped to [`RightOfWayRule`]s.
//!
//! The CSV is compiled into the binary so the product never reads files it did not ship.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::{Obligation, RightOfWayRule, Zone};

/// The researched table, as shipped.
pub const SHIPPED_CSV: &str = include_str!("../data/us_state_crosswalk_laws.csv");

/// Massachusetts' "within 10 feet" of the driver's half, m.
const TEN_FEET_M: f64 = 3.048;

/// A two-letter USPS state code (or `DC`), upper case.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(into = "String")]
pub struct StateCode([u8; 2]);

impl StateCode {
    /// Accepts two ASCII letters in either case.
    pub fn parse(text: &str) -> Result<StateCode, RuleTableError> {
        match text.as_bytes() {
            [a, b] if a.is_ascii_alphabetic() && b.is_ascii_alphabetic() => {
                Ok(StateCode([a.to_ascii_uppercase(), b.to_ascii_uppercase()]))
            }
            _ => Err(RuleTableError::BadStateCode(
                text.chars().take(16).collect(),
            )),
        }
    }

    pub fn as_str(&self) -> &str {
        // Both bytes are ASCII letters by construction.
        std::str::from_utf8(&self.0).unwrap_or("??")
    }
}

impl std::fmt::Display for StateCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl From<StateCode> for String {
    fn from(code: StateCode) -> String {
        code.as_str().to_owned()
    }
}

/// One jurisdiction's row, mapped to a rule.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JurisdictionRule {
    pub state_code: StateCode,
    pub state_name: String,
    pub rule: RightOfWayRule,
    /// False where the research found no statute text: the rule is the conservative
    /// default (stop, full roadway), not the law.
    pub verified: bool,
    pub statute: String,
    pub sources: Vec<String>,
}

/// A problem in a rule table.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RuleTableError {
    #[error("line {line}: {message}")]
    Csv { line: u64, message: String },
    #[error("{0:?} is not a two-letter state code")]
    BadStateCode(String),
    #[error("line {line}: unknown {column} {value:?}")]
    UnknownValue {
        line: u64,
        column: &'static str,
        value: String,
    },
    #[error("line {line}: extent \"other\" for {state} has no known zone (only DC, MA, NE, OR and VA are mapped)")]
    UnmappedOther { line: u64, state: String },
    #[error("line {line}: {state} appears twice")]
    Duplicate { line: u64, state: String },
}

#[derive(Debug, serde::Deserialize)]
struct Row {
    state_code: String,
    state_name: String,
    obligation: String,
    extent: String,
    extra_lane: String,
    statute: String,
    source: String,
}

/// Rules by state code.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RuleTable {
    rows: BTreeMap<StateCode, JurisdictionRule>,
}

impl RuleTable {
    /// The table compiled into the binary, parsed once per process (every store open
    /// and every fresh settings snapshot asks for it).
    pub fn shipped() -> RuleTable {
        static SHIPPED: std::sync::OnceLock<RuleTable> = std::sync::OnceLock::new();
        // The shipped CSV is checked by this crate's tests; a failure here is a build
        // defect, never an input from outside.
        SHIPPED
            .get_or_init(|| {
                RuleTable::from_csv(SHIPPED_CSV)
                    .unwrap_or_else(|err| panic!("shipped rule table: {err}"))
            })
            .clone()
    }

    /// Parses a table in the shipped CSV's format.
    pub fn from_csv(text: &str) -> Result<RuleTable, RuleTableError> {
        let mut reader = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .from_reader(text.as_bytes());
        let mut rows = BTreeMap::new();
        for record in reader.deserialize::<Row>() {
            let row = record.map_err(|err| RuleTableError::Csv {
                line: err.position().map_or(0, |pos| pos.line()),
                message: err.to_string(),
            })?;
            let line = rows.len() as u64 + 2;
            let parsed = map_row(row, line)?;
            let code = parsed.state_code;
            if rows.insert(code, parsed).is_some() {
                return Err(RuleTableError::Duplicate {
                    line,
                    state: code.to_string(),
                });
            }
        }
        Ok(RuleTable { rows })
    }

    pub fn get(&self, code: StateCode) -> Option<&JurisdictionRule> {
        self.rows.get(&code)
    }

    pub fn iter(&self) -> impl Iterator<Item = &JurisdictionRule> {
        self.rows.values()
    }

    pub fn len(&self) -> usize {
        self.rows.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
}

fn map_row(row: Row, line: u64) -> Result<JurisdictionRule, RuleTableError> {
    let state_code = StateCode::parse(&row.state_code)?;
    let unknown = |column: &'static str, value: &str| RuleTableError::UnknownValue {
        line,
        column,
        value: value.chars().take(32).collect(),
    };
    let extra_lane = match row.extra_lane.as_str() {
        "true" => true,
        "false" => false,
        other => return Err(unknown("extra_lane", other)),
    };
    let obligation = match row.obligation.as_str() {
        "stop" => Some(Obligation::Stop),
        "yield" => Some(Obligation::Yield),
        "unknown" => None,
        other => return Err(unknown("obligation", other)),
    };
    let zone = match row.extent.as_str() {
        "full_roadway" => Some(Zone::FullRoadway),
        "half_roadway" => Some(Zone::HalfRoadway {
            extra_lane,
            extra_margin_m: 0.0,
        }),
        "other" => Some(match state_code.as_str() {
            // "The driver's lane or the adjacent lane."
            "DC" | "NE" | "OR" | "VA" => Zone::Lanes { adjacent: 1 },
            // "The driver's half, or within 10 feet of it."
            "MA" => Zone::HalfRoadway {
                extra_lane: false,
                extra_margin_m: TEN_FEET_M,
            },
            _ => {
                return Err(RuleTableError::UnmappedOther {
                    line,
                    state: state_code.to_string(),
                })
            }
        }),
        "unknown" => None,
        other => return Err(unknown("extent", other)),
    };
    let (rule, verified) = match (obligation, zone) {
        (Some(obligation), Some(zone)) => (RightOfWayRule { obligation, zone }, true),
        (obligation, zone) => (
            RightOfWayRule {
                obligation: obligation.unwrap_or(Obligation::Stop),
                zone: zone.unwrap_or(Zone::FullRoadway),
            },
            false,
        ),
    };
    Ok(JurisdictionRule {
        state_code,
        state_name: row.state_name,
        rule,
        verified,
        statute: row.statute,
        sources: row
            .source
            .split(" | ")
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(str::to_owned)
            .collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rule(code: &str) -> JurisdictionRule {
        RuleTable::shipped()
            .get(StateCode::parse(code).unwrap())
            .cloned()
            .unwrap()
    }

    #[test]
    fn shipped_table_has_fifty_states_and_dc() {
        let table = RuleTable::shipped();
        assert_eq!(table.len(), 51);
        assert!(table.iter().all(|row| row.rule.validate().is_ok()));
        assert!(table
            .iter()
            .filter(|row| row.verified)
            .all(|row| !row.sources.is_empty()));
    }

    #[test]
    fn rows_map_to_the_statutes_reading() {
        assert_eq!(
            rule("CA").rule,
            RightOfWayRule {
                obligation: Obligation::Yield,
                zone: Zone::FullRoadway
            }
        );
        assert_eq!(
            rule("GA").rule.zone,
            Zone::HalfRoadway {
                extra_lane: true,
                extra_margin_m: 0.0
            }
        );
        assert_eq!(rule("VA").rule.zone, Zone::Lanes { adjacent: 1 });
        assert_eq!(rule("DC").rule.obligation, Obligation::Stop);
        assert_eq!(
            rule("MA").rule.zone,
            Zone::HalfRoadway {
                extra_lane: false,
                extra_margin_m: TEN_FEET_M
            }
        );
        assert_eq!(
            rule("LA").statute,
            "La. R.S. 32:212(A) (Acts 2011, No. 244)"
        );
    }

    #[test]
    fn unknown_rows_are_conservative_and_unverified() {
        for code in ["ND", "WV"] {
            let row = rule(code);
            assert_eq!(row.rule, RightOfWayRule::CONSERVATIVE);
            assert!(!row.verified);
        }
        let unverified = RuleTable::shipped().iter().filter(|r| !r.verified).count();
        assert_eq!(unverified, 2);
    }

    #[test]
    fn bad_tables_are_rejected_with_the_line() {
        let header = "state_code,state_name,obligation,extent,extra_lane,statute,source\n";
        let bad = format!("{header}CA,California,maybe,full_roadway,false,x,y\n");
        assert!(matches!(
            RuleTable::from_csv(&bad),
            Err(RuleTableError::UnknownValue {
                line: 2,
                column: "obligation",
                ..
            })
        ));
        let dup = format!("{header}CA,California,stop,full_roadway,false,x,y\nca,California,stop,full_roadway,false,x,y\n");
        assert!(matches!(
            RuleTable::from_csv(&dup),
            Err(RuleTableError::Duplicate { .. })
        ));
        let other = format!("{header}TX,Texas,stop,other,false,x,y\n");
        assert!(matches!(
            RuleTable::from_csv(&other),
            Err(RuleTableError::UnmappedOther { .. })
        ));
        let code = format!("{header}C1,Nowhere,stop,full_roadway,false,x,y\n");
        assert!(matches!(
            RuleTable::from_csv(&code),
            Err(RuleTableError::BadStateCode(_))
        ));
        assert!(RuleTable::from_csv("not,a\ncsv").is_err());
    }
}
