//! Right-of-way rules (design constraint 1.b): what the law obliges, and which part of
//! the crosswalk counts (the paper's `x_F`).

use serde::{Deserialize, Serialize};

use super::geometry::RoadGeometry;

/// What the driver owes a pedestrian in the zone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Obligation {
    /// Must come to rest before the stopping point while a pedestrian is on the roadway
    /// inside the zone: no passing on time advantage.
    Stop,
    /// May pass ahead of a pedestrian whose time advantage exceeds `tau_max`.
    Yield,
}

/// Which lateral stretch of the crosswalk counts (SPEC section 2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", from = "ZoneText")]
pub enum Zone {
    /// The whole crosswalk, curb to curb.
    FullRoadway,
    /// The ego's half of the road, reaching one more lane when `extra_lane` is set and a
    /// further `extra_margin_m` metres on the far side (Massachusetts' "within 10 feet").
    HalfRoadway {
        #[serde(default)]
        extra_lane: bool,
        #[serde(default)]
        extra_margin_m: f64,
    },
    /// The ego's lane and `adjacent` lanes on either side of it.
    Lanes { adjacent: u8 },
}

/// How a [`Zone`] is read: the same JSON, but `full_roadway` is a struct variant without
/// fields. serde ignores `deny_unknown_fields` for a unit variant of an internally
/// tagged enum, so `{"kind": "full_roadway", "extra_lane": true}` would be accepted with
/// its `extra_lane` silently dropped, where the other kinds refuse a field they do not
/// have.
#[derive(Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
enum ZoneText {
    FullRoadway {},
    HalfRoadway {
        #[serde(default)]
        extra_lane: bool,
        #[serde(default)]
        extra_margin_m: f64,
    },
    Lanes {
        #[serde(deserialize_with = "whole_number")]
        adjacent: u8,
    },
}

/// A lane count. JSON Schema counts `4.0` as an integer, and so does the API's
/// document: a whole number written with a fraction is that number.
fn whole_number<'de, D: serde::Deserializer<'de>>(deserializer: D) -> Result<u8, D::Error> {
    use serde::de::{Error, Unexpected, Visitor};

    struct Whole;

    impl Visitor<'_> for Whole {
        type Value = u8;

        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("a whole number in [0, 255]")
        }

        fn visit_u64<E: Error>(self, v: u64) -> Result<u8, E> {
            u8::try_from(v).map_err(|_| E::invalid_value(Unexpected::Unsigned(v), &self))
        }

        fn visit_i64<E: Error>(self, v: i64) -> Result<u8, E> {
            u8::try_from(v).map_err(|_| E::invalid_value(Unexpected::Signed(v), &self))
        }

        fn visit_f64<E: Error>(self, v: f64) -> Result<u8, E> {
            if v.fract() == 0.0 && (0.0..=255.0).contains(&v) {
                // Whole and in range: the conversion is exact.
                Ok(v as u8)
            } else {
                Err(E::invalid_value(Unexpected::Float(v), &self))
            }
        }
    }

    deserializer.deserialize_any(Whole)
}

impl From<ZoneText> for Zone {
    fn from(text: ZoneText) -> Zone {
        match text {
            ZoneText::FullRoadway {} => Zone::FullRoadway,
            ZoneText::HalfRoadway {
                extra_lane,
                extra_margin_m,
            } => Zone::HalfRoadway {
                extra_lane,
                extra_margin_m,
            },
            ZoneText::Lanes { adjacent } => Zone::Lanes { adjacent },
        }
    }
}

/// One jurisdiction's rule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RightOfWayRule {
    pub obligation: Obligation,
    pub zone: Zone,
}

/// Largest `extra_margin_m` a rule may carry.
pub const MAX_EXTRA_MARGIN_M: f64 = 50.0;
/// Largest `adjacent` lane count a rule may carry.
pub const MAX_ADJACENT_LANES: u8 = 16;

/// A rule whose numbers are out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} is out of range: {expected}")]
pub struct RuleError {
    pub field: &'static str,
    pub expected: &'static str,
}

impl RightOfWayRule {
    /// The most conservative rule: stop for a pedestrian anywhere on the crosswalk.
    pub const CONSERVATIVE: RightOfWayRule = RightOfWayRule {
        obligation: Obligation::Stop,
        zone: Zone::FullRoadway,
    };

    pub fn validate(&self) -> Result<(), RuleError> {
        match self.zone {
            Zone::HalfRoadway { extra_margin_m, .. }
                if !(extra_margin_m.is_finite()
                    && (0.0..=MAX_EXTRA_MARGIN_M).contains(&extra_margin_m)) =>
            {
                Err(RuleError {
                    field: "zone.extra_margin_m",
                    expected: "a finite number in [0, 50] metres",
                })
            }
            Zone::Lanes { adjacent } if adjacent > MAX_ADJACENT_LANES => Err(RuleError {
                field: "zone.adjacent",
                expected: "an integer in [0, 16]",
            }),
            _ => Ok(()),
        }
    }

    /// The zone as a lateral interval `[low, high]` of the road frame (y = 0 at the
    /// ego's right curb), clipped to the roadway. A margin that is not a number widens
    /// the zone to the full roadway, the conservative reading.
    pub fn zone_interval_m(&self, road: &RoadGeometry, ego_lane: u8) -> (f64, f64) {
        let width = road.roadway_width_m();
        let lane = road.lane_width_m;
        match self.zone {
            Zone::FullRoadway => (0.0, width),
            Zone::HalfRoadway {
                extra_lane,
                extra_margin_m,
            } => {
                let extra = if extra_lane { lane } else { 0.0 } + extra_margin_m;
                let high = width / 2.0 + extra;
                (
                    0.0,
                    if high.is_nan() {
                        width
                    } else {
                        high.min(width)
                    },
                )
            }
            Zone::Lanes { adjacent } => {
                let ego = f64::from(ego_lane);
                let adjacent = f64::from(adjacent);
                let low = ((ego - adjacent) * lane).max(0.0);
                let high = ((ego + 1.0 + adjacent) * lane).min(width);
                (low, high)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FOUR_LANES: RoadGeometry = RoadGeometry {
        lanes: 4,
        lane_width_m: 3.5,
        crosswalk_width_m: 3.0,
    };

    fn zone(zone: Zone, ego_lane: u8) -> (f64, f64) {
        RightOfWayRule {
            obligation: Obligation::Yield,
            zone,
        }
        .zone_interval_m(&FOUR_LANES, ego_lane)
    }

    #[test]
    fn zones_cover_the_stretch_the_statutes_name() {
        assert_eq!(zone(Zone::FullRoadway, 0), (0.0, 14.0));
        let half = Zone::HalfRoadway {
            extra_lane: false,
            extra_margin_m: 0.0,
        };
        assert_eq!(zone(half, 1), (0.0, 7.0));
        let half_and_lane = Zone::HalfRoadway {
            extra_lane: true,
            extra_margin_m: 0.0,
        };
        assert_eq!(zone(half_and_lane, 0), (0.0, 10.5));
        let massachusetts = Zone::HalfRoadway {
            extra_lane: false,
            extra_margin_m: 3.048,
        };
        assert_eq!(zone(massachusetts, 0), (0.0, 10.048));
        assert_eq!(zone(Zone::Lanes { adjacent: 1 }, 0), (0.0, 7.0));
        assert_eq!(zone(Zone::Lanes { adjacent: 1 }, 1), (0.0, 10.5));
        assert_eq!(zone(Zone::Lanes { adjacent: 0 }, 1), (3.5, 7.0));
    }

    #[test]
    fn zone_never_reaches_past_the_far_curb() {
        let huge = Zone::HalfRoadway {
            extra_lane: true,
            extra_margin_m: 50.0,
        };
        assert_eq!(zone(huge, 0), (0.0, 14.0));
        assert_eq!(zone(Zone::Lanes { adjacent: 16 }, 1), (0.0, 14.0));
    }

    #[test]
    fn out_of_range_rules_are_rejected() {
        let rule = RightOfWayRule {
            obligation: Obligation::Stop,
            zone: Zone::HalfRoadway {
                extra_lane: false,
                extra_margin_m: f64::NAN,
            },
        };
        assert_eq!(rule.validate().unwrap_err().field, "zone.extra_margin_m");
        let rule = RightOfWayRule {
            obligation: Obligation::Stop,
            zone: Zone::Lanes { adjacent: 17 },
        };
        assert_eq!(rule.validate().unwrap_err().field, "zone.adjacent");
        assert!(RightOfWayRule::CONSERVATIVE.validate().is_ok());
    }

    #[test]
    fn every_zone_kind_refuses_a_field_it_does_not_have() {
        for text in [
            r#"{"kind": "full_roadway", "extra_lane": true}"#,
            r#"{"kind": "half_roadway", "adjacent": 1}"#,
            r#"{"kind": "lanes", "adjacent": 1, "extra_margin_m": 2.0}"#,
        ] {
            assert!(serde_json::from_str::<Zone>(text).is_err(), "{text}");
        }
        for zone in [
            Zone::FullRoadway,
            Zone::HalfRoadway {
                extra_lane: true,
                extra_margin_m: 3.048,
            },
            Zone::Lanes { adjacent: 2 },
        ] {
            let text = serde_json::to_string(&zone).unwrap();
            assert_eq!(serde_json::from_str::<Zone>(&text).unwrap(), zone, "{text}");
        }
        assert_eq!(
            serde_json::from_str::<Zone>(r#"{"kind": "full_roadway"}"#).unwrap(),
            Zone::FullRoadway
        );
    }

    #[test]
    fn a_lane_count_is_any_whole_number_however_written() {
        let lanes = |text: &str| serde_json::from_str::<Zone>(text);
        for text in [
            r#"{"kind": "lanes", "adjacent": 4}"#,
            r#"{"kind": "lanes", "adjacent": 4.0}"#,
            r#"{"kind": "lanes", "adjacent": 4e0}"#,
        ] {
            assert_eq!(lanes(text).unwrap(), Zone::Lanes { adjacent: 4 }, "{text}");
        }
        for text in [
            r#"{"kind": "lanes", "adjacent": 4.5}"#,
            r#"{"kind": "lanes", "adjacent": -1}"#,
            r#"{"kind": "lanes", "adjacent": 256.0}"#,
            r#"{"kind": "lanes", "adjacent": "4"}"#,
        ] {
            assert!(lanes(text).is_err(), "{text}");
        }
    }
}
