//! The README's results table from `eval run --out` folders.

use crate::GroupSummary;
use anyhow::{Context, Result};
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
