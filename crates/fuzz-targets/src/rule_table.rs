//! The `rule_table` target: the rule-table loader on any text.

use crosswalk_law::rule_table::RuleTable;

/// The rule-table loader on any text: a table or an error, and a table it accepts has
/// only valid rules, each under its own state code.
pub fn rule_table(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(table) = RuleTable::from_csv(text) {
        for row in table.iter() {
            assert!(
                row.rule.validate().is_ok(),
                "the loader accepted an invalid rule: {row:?}"
            );
            assert_eq!(
                table.get(row.state_code).map(|found| found.state_code),
                Some(row.state_code)
            );
        }
    }
}
