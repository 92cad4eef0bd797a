//! `dlo sweep run|status|report`.

use std::path::Path;

use anyhow::{Context, Result};

use super::{Globals, progress_bar};
use crate::experiment::runner::{self, CellState, RunOptions};
use crate::experiment::{ExperimentSpec, report, sweep_dir};
use crate::progress::Reporter;

pub fn load_spec(path: &Path) -> Result<ExperimentSpec> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    ExperimentSpec::parse(&text).map_err(|m| anyhow::anyhow!("{}: {m}", path.display()))
}

pub fn run(g: &Globals, spec_path: &Path, jobs: usize, quick: bool, quiet: bool) -> Result<()> {
    let spec = load_spec(spec_path)?;
    let (reporter, rx) = Reporter::channel();
    let drawer = progress_bar::spawn(rx, quiet);
    let res = runner::run(&spec, &g.runs, &RunOptions { jobs, quick }, &reporter);
    drop(reporter);
    let _ = drawer.join();
    let s = res?;
    println!("sweep {}: {} cells done now, {} were done before, {} failed", spec.name, s.done, s.skipped, s.failed);
    let files = report::write(&g.runs, &spec.name).map_err(anyhow::Error::msg)?;
    println!("report: {}", files.markdown.display());
    Ok(())
}

pub fn status(g: &Globals, name: &str) -> Result<()> {
    let dir = sweep_dir(&g.runs, name);
    let spec = runner::stored_spec(&dir)?;
    let cells = spec.cells();
    let mut counts = std::collections::BTreeMap::new();
    println!("sweep {name} ({:?}{}), {} cells:", spec.kind, if dir.join("quick").exists() { ", quick" } else { "" }, cells.len());
    for c in &cells {
        let st = runner::cell_state(&dir, &c.id);
        *counts.entry(format!("{st:?}")).or_insert(0) += 1;
        let extra = match st {
            CellState::Failed => std::fs::read_to_string(runner::cell_dir(&dir, &c.id).join("failed.json")).ok().and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok()).and_then(|v| v["error"].as_str().map(|s| format!(": {s}"))).unwrap_or_default(),
            _ => String::new(),
        };
        println!("  {:<12} {}{extra}", format!("{st:?}").to_lowercase(), c.id);
    }
    println!("{}", counts.iter().map(|(k, v)| format!("{v} {}", k.to_lowercase())).collect::<Vec<_>>().join(", "));
    Ok(())
}

pub fn report(g: &Globals, name: &str) -> Result<()> {
    let f = report::write(&g.runs, name).map_err(anyhow::Error::msg)?;
    println!("{}\n{}", f.markdown.display(), f.csv.display());
    for p in &f.figures {
        println!("{}", p.display());
    }
    if let Some(r) = f.recording {
        println!("{}", r.display());
    }
    Ok(())
}
