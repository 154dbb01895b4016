//! The configuration in force: the right-of-way rules (shipped table plus operator
//! overrides) and the controller parameters. Readers take a snapshot (`Arc`) per tick;
//! writers publish a whole new snapshot, so a tick never sees half a change.

use std::collections::BTreeMap;
use std::sync::{Arc, RwLock};

use serde::Serialize;

use crate::pomdp_tables::PomdpTables;
use crosswalk_law::policy::{AnyPolicy, HybridLaw, PolicyKind};
use crosswalk_law::rule_table::{RuleTable, StateCode};
use crosswalk_law::{Params, RightOfWayRule};

/// A state's rule as it applies now.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EffectiveRule {
    pub state_code: StateCode,
    pub state_name: String,
    pub rule: RightOfWayRule,
    /// False for rows the research could not confirm (and not overridden).
    pub verified: bool,
    /// True when an operator's override replaces the shipped row.
    pub overridden: bool,
    /// Revision of the override (0 for the shipped row): the ETag of this resource.
    pub revision: u64,
    /// The shipped table's row, in force when there is no override.
    pub shipped: ShippedRule,
}

/// A state's row of the shipped rule table: the rule the research found and where.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ShippedRule {
    pub rule: RightOfWayRule,
    /// False where the research found no statute text: the rule is the conservative
    /// default, not the law.
    pub verified: bool,
    /// The statute the rule comes from, as the research cites it.
    pub statute: String,
    /// Where the research read it (addresses).
    pub sources: Vec<String>,
}

#[derive(Debug, Clone)]
pub struct Settings {
    shipped: Arc<RuleTable>,
    overrides: BTreeMap<StateCode, (RightOfWayRule, u64)>,
    params: Params,
    params_revision: u64,
    /// Where the POMDP's solved tables come from; `None`: this instance has none, and
    /// a request for the POMDP is refused (or, arriving otherwise, drives the hybrid).
    pomdp: Option<Arc<PomdpTables>>,
    /// The policy `params.policy` names, resolved once per change of parameters.
    policy: AnyPolicy,
}

impl Settings {
    pub fn new(shipped: Arc<RuleTable>, params: Params) -> Settings {
        let mut settings = Settings {
            shipped,
            overrides: BTreeMap::new(),
            params,
            params_revision: 0,
            pomdp: None,
            policy: AnyPolicy::Hybrid(HybridLaw),
        };
        settings.policy = settings.resolve_policy();
        settings
    }

    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The policy that drives the vehicles.
    pub fn policy(&self) -> &AnyPolicy {
        &self.policy
    }

    pub fn pomdp_tables(&self) -> Option<&Arc<PomdpTables>> {
        self.pomdp.as_ref()
    }

    /// These settings with POMDP tables from `tables` (solving the one the parameters
    /// name, if they name the POMDP and it is not solved yet).
    pub fn with_pomdp_tables(&self, tables: Arc<PomdpTables>) -> Settings {
        let mut next = Settings {
            pomdp: Some(tables),
            ..self.clone()
        };
        next.policy = next.resolve_policy();
        next
    }

    /// The POMDP, when the parameters name it and it can be had; otherwise the hybrid
    /// law, with the reason logged. Solves the table if it is not in memory or cached:
    /// callers that must not wait prepare it first ([`PomdpTables::policy_for`]).
    fn resolve_policy(&self) -> AnyPolicy {
        if self.params.policy == PolicyKind::Hybrid {
            return AnyPolicy::Hybrid(HybridLaw);
        }
        if let AnyPolicy::Pomdp(current) = &self.policy {
            if current.is_solved_for(&self.params) {
                return self.policy.clone();
            }
        }
        match self
            .pomdp
            .as_ref()
            .map(|tables| tables.policy_for(&self.params))
        {
            Some(Ok((policy, _))) => AnyPolicy::Pomdp(policy),
            Some(Err(err)) => {
                tracing::error!(error = %err, "POMDP unavailable: the hybrid law drives");
                AnyPolicy::Hybrid(HybridLaw)
            }
            None => {
                tracing::error!(
                    "POMDP requested but this instance has no POMDP tables: the hybrid law drives"
                );
                AnyPolicy::Hybrid(HybridLaw)
            }
        }
    }

    pub fn params_revision(&self) -> u64 {
        self.params_revision
    }

    /// The rule in force for `code`, or `None` for a code the table does not know.
    pub fn rule(&self, code: StateCode) -> Option<EffectiveRule> {
        let row = self.shipped.get(code)?;
        let shipped = ShippedRule {
            rule: row.rule,
            verified: row.verified,
            statute: row.statute.clone(),
            sources: row.sources.clone(),
        };
        Some(match self.overrides.get(&code) {
            Some(&(rule, revision)) => EffectiveRule {
                state_code: code,
                state_name: row.state_name.clone(),
                rule,
                verified: true,
                overridden: true,
                revision,
                shipped,
            },
            None => EffectiveRule {
                state_code: code,
                state_name: row.state_name.clone(),
                rule: row.rule,
                verified: row.verified,
                overridden: false,
                revision: 0,
                shipped,
            },
        })
    }

    /// Just the rule for `code`, without allocating: the control loop's lookup.
    pub fn rule_only(&self, code: StateCode) -> Option<RightOfWayRule> {
        match self.overrides.get(&code) {
            Some(&(rule, _)) => Some(rule),
            None => self.shipped.get(code).map(|row| row.rule),
        }
    }

    /// The jurisdictions whose shipped row an operator replaced.
    pub fn overridden_states(&self) -> Vec<StateCode> {
        self.overrides.keys().copied().collect()
    }

    pub fn rules(&self) -> Vec<EffectiveRule> {
        self.shipped
            .iter()
            .filter_map(|row| self.rule(row.state_code))
            .collect()
    }

    pub fn with_rule(&self, code: StateCode, rule: RightOfWayRule, revision: u64) -> Settings {
        let mut next = self.clone();
        next.overrides.insert(code, (rule, revision));
        next
    }

    pub fn without_rule(&self, code: StateCode) -> Settings {
        let mut next = self.clone();
        next.overrides.remove(&code);
        next
    }

    pub fn with_params(&self, params: Params, revision: u64) -> Settings {
        let mut next = Settings {
            params,
            params_revision: revision,
            ..self.clone()
        };
        next.policy = next.resolve_policy();
        next
    }
}

/// The shared, swappable snapshot.
#[derive(Debug)]
pub struct LiveSettings {
    current: RwLock<Arc<Settings>>,
}

impl LiveSettings {
    pub fn new(settings: Settings) -> LiveSettings {
        LiveSettings {
            current: RwLock::new(Arc::new(settings)),
        }
    }

    pub fn snapshot(&self) -> Arc<Settings> {
        // A poisoned lock only means a writer panicked between two whole snapshots;
        // the snapshot itself is intact.
        match self.current.read() {
            Ok(guard) => Arc::clone(&guard),
            Err(poisoned) => Arc::clone(&poisoned.into_inner()),
        }
    }

    /// Replaces the snapshot with `change(current)`.
    pub fn update(&self, change: impl FnOnce(&Settings) -> Settings) -> Arc<Settings> {
        let mut guard = match self.current.write() {
            Ok(guard) => guard,
            Err(poisoned) => poisoned.into_inner(),
        };
        let next = Arc::new(change(&guard));
        *guard = Arc::clone(&next);
        next
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crosswalk_law::{ControllerParams, Obligation, Zone};

    fn settings() -> Settings {
        Settings::new(
            Arc::new(RuleTable::shipped()),
            ControllerParams::SIMULATION.validate().unwrap(),
        )
    }

    #[test]
    fn overrides_replace_and_restore_the_shipped_row() {
        let ca = StateCode::parse("CA").unwrap();
        let stop = RightOfWayRule {
            obligation: Obligation::Stop,
            zone: Zone::FullRoadway,
        };
        let base = settings();
        assert_eq!(base.rule(ca).unwrap().rule.obligation, Obligation::Yield);
        let changed = base.with_rule(ca, stop, 7);
        let effective = changed.rule(ca).unwrap();
        assert_eq!(effective.rule, stop);
        assert!(effective.overridden);
        assert_eq!(effective.revision, 7);
        assert_eq!(changed.rule_only(ca), Some(stop));
        let restored = changed.without_rule(ca);
        assert_eq!(restored.rule(ca), base.rule(ca));
        assert_eq!(base.rules().len(), 51);
        assert!(base.rule(StateCode::parse("ZZ").unwrap()).is_none());
    }

    #[test]
    fn snapshots_taken_before_an_update_keep_their_values() {
        let live = LiveSettings::new(settings());
        let before = live.snapshot();
        let params = ControllerParams {
            speed_limit_mps: 9.0,
            ..ControllerParams::SIMULATION
        }
        .validate()
        .unwrap();
        live.update(|s| s.with_params(params, 3));
        assert_eq!(before.params().speed_limit_mps, 4.5);
        assert_eq!(live.snapshot().params().speed_limit_mps, 9.0);
        assert_eq!(live.snapshot().params_revision(), 3);
    }
}
