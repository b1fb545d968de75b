//! The README's results table from `eval run --out` folders.

use crate::GroupSummary;
use anyhow::{bail, Context, Result};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

fn read_groups(dir: &Path) -> Result<Vec<GroupSummary>> {
    let path = dir.join("summary.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let value: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    serde_json::from_value(value["groups"].clone()).with_context(|| format!("{}: no `groups` list", path.display()))
}

/// One markdown row per `(label, folder)`; columns are the map groups in the first folder's
/// order: mean / worst coverage, collision rate, mean metres and coverage per metre (% of the
/// map per metre driven) per group, then the training
/// wall time from the folder's `training_s` file (`-` without one).
pub fn markdown(rows: &[(String, PathBuf)]) -> Result<String> {
    let mut tables = Vec::new();
    for (label, dir) in rows {
        let training = std::fs::read_to_string(dir.join("training_s")).ok().and_then(|t| t.trim().parse::<f64>().ok());
        tables.push((label, read_groups(dir)?, training));
    }
    let groups: Vec<String> = tables.first().map(|t| t.1.iter().map(|g| g.group.clone()).collect()).unwrap_or_default();
    let mut s = String::from("| controller |");
    for g in &groups {
        let _ = write!(s, " {g}: mean / worst cov, coll, m, %/m |");
    }
    s.push_str(" training wall time |\n|---|");
    for _ in &groups {
        s.push_str("---|");
    }
    s.push_str("---|\n");
    for (label, summaries, training) in &tables {
        let _ = write!(s, "| {label} |");
        for g in &groups {
            match summaries.iter().find(|x| &x.group == g) {
                Some(x) => {
                    let _ = write!(
                        s,
                        " {:.1} / {:.1} %, {:.0} %, {:.0} m, {:.2} |",
                        100.0 * x.coverage_mean,
                        100.0 * x.coverage_worst,
                        100.0 * x.collision_rate,
                        x.distance_mean_m,
                        x.coverage_pct_per_m
                    );
                }
                None => s.push_str(" - |"),
            }
        }
        match training {
            Some(t) => {
                let _ = writeln!(s, " {:.0} s |", t);
            }
            None => s.push_str(" - |\n"),
        }
    }
    Ok(s)
}

/// One markdown row per `(label, folder)` and map group of the folder: the label split at `|`
/// into the first `columns`, then the group (when a folder holds several), mean / worst
/// coverage, collision rate, mean metres, coverage per metre and mean steps.
pub fn markdown_long(columns: &[&str], rows: &[(String, PathBuf)]) -> Result<String> {
    let mut body = String::new();
    let mut several_groups = false;
    let mut lines = Vec::new();
    for (label, dir) in rows {
        let cells: Vec<&str> = label.split('|').map(str::trim).collect();
        if cells.len() != columns.len() {
            bail!("row `{label}`: {} cell(s) for the {} column(s) {columns:?}", cells.len(), columns.len());
        }
        let groups = read_groups(dir)?;
        several_groups |= groups.len() > 1;
        for g in groups {
            lines.push((cells.join(" | "), g));
        }
    }
    let mut s = format!("| {} |", columns.join(" | "));
    if several_groups {
        s.push_str(" maps |");
    }
    s.push_str(" mean / worst coverage | collisions | metres | %/m | steps |\n|");
    for _ in 0..columns.len() + usize::from(several_groups) + 5 {
        s.push_str("---|");
    }
    s.push('\n');
    for (cells, g) in lines {
        let _ = write!(body, "| {cells} |");
        if several_groups {
            let _ = write!(body, " {} |", g.group);
        }
        let _ = writeln!(
            body,
            " {:.1} / {:.1} % | {:.0} % | {:.0} m | {:.2} | {:.0} |",
            100.0 * g.coverage_mean,
            100.0 * g.coverage_worst,
            100.0 * g.collision_rate,
            g.distance_mean_m,
            g.coverage_pct_per_m,
            g.steps_mean
        );
    }
    s.push_str(&body);
    Ok(s)
}
