//! Markdown pieces shared by the report and the records drawn beside it.

use std::fmt::Write;

/// A Markdown table: the head, its rule, one line per row, a blank line.
pub(crate) fn md_table<const N: usize>(m: &mut String, head: [&str; N], rows: &[[String; N]]) {
    let _ = writeln!(m, "| {} |", head.join(" | "));
    let _ = writeln!(m, "|{}", "---|".repeat(N));
    for r in rows {
        let _ = writeln!(m, "| {} |", r.join(" | "));
    }
    m.push('\n');
}
