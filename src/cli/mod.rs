//! The command-line front end: each function runs one `dlo` command and prints its result.
//! Argument parsing lives in `main.rs`; the work lives in the library modules.

pub mod bench;
pub mod dataset;
pub mod demo;
pub mod docs;
pub mod export;
pub mod learn;
pub mod plan;
pub mod progress_bar;
pub mod record;
pub mod recorded;
pub mod robot;
pub mod sim;
pub mod sweep;
pub mod values;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::dataset::{Dataset, DatasetInfo, registry};
use crate::geometry::l3;

/// A dataset, named by `--dataset D` or, as before, by the positional argument.
#[derive(Debug, clap::Args, Clone)]
pub struct DatasetArg {
    /// Dataset folder, or the name of one under runs/datasets/ (the same as --dataset).
    #[arg(value_name = "DATASET", required_unless_present = "dataset")]
    pub dir: Option<String>,
    /// Dataset folder, or the name of one under runs/datasets/.
    #[arg(long = "dataset", value_name = "DATASET", conflicts_with = "dir")]
    pub dataset: Option<String>,
}

impl DatasetArg {
    pub fn get(self) -> String {
        self.dataset.or(self.dir).unwrap_or_default()
    }
}

/// `dlo metric …`.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum MetricCmd {
    /// L3 distance between two point lists (files with one `x y z` per line).
    L3 {
        /// The first point file.
        a: PathBuf,
        /// The second point file (as many points as the first).
        b: PathBuf,
        /// Print JSON instead of the number alone.
        #[arg(long)]
        json: bool,
    },
}

/// Global options shared by all commands.
#[derive(Debug, Clone)]
pub struct Globals {
    /// The folder everything is written to (default `runs/`).
    pub runs: PathBuf,
    /// A rig description to use instead of the built-in one.
    pub rig: Option<PathBuf>,
}

impl Globals {
    pub fn rig(&self) -> Result<crate::robot::Rig> {
        match &self.rig {
            Some(p) => Ok(crate::robot::Rig::load(p)?),
            None => Ok(crate::robot::Rig::builtin()),
        }
    }
}

/// `dlo dataset check DIR`.
pub fn dataset_check(g: &Globals, dir: &str, json: bool) -> Result<()> {
    let dir = registry::resolve(dir, &g.runs);
    let (meta, counts) = crate::dataset::check(&dir)?;
    if json {
        let splits: serde_json::Map<String, serde_json::Value> = counts
            .iter()
            .map(|(split, n)| (split.name().to_string(), (*n).into()))
            .collect();
        let v = serde_json::json!({
            "dataset": dir,
            "ok": true,
            "cable": meta.as_ref().map(|m| m.cable.clone()),
            "length_m": meta.as_ref().map(|m| m.length_m),
            "origin": meta.as_ref().map(|m| format!("{:?}", m.origin).to_lowercase()),
            "samples": splits,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!("{}: ok", dir.display());
    if let Some(m) = meta {
        println!(
            "  {} cable, {:.1} cm, {:?}",
            m.cable,
            m.length_m * 100.0,
            m.origin
        );
    }
    for (split, n) in counts {
        println!("  {:<5} {:>7} samples", split.name(), n);
    }
    Ok(())
}

/// `dlo dataset info DIR`.
pub fn dataset_info(g: &Globals, dir: &str, json: bool) -> Result<()> {
    let dir = registry::resolve(dir, &g.runs);
    let ds = Dataset::load(&dir)?;
    let info = DatasetInfo::of(&ds);
    if json {
        println!("{}", serde_json::to_string_pretty(&info)?);
    } else {
        print!("{}", info.render(ds.meta.as_ref()));
    }
    Ok(())
}

/// `dlo dataset list [DIR...]`.
pub fn dataset_list(g: &Globals, extra: &[PathBuf], json: bool) -> Result<()> {
    let found = registry::discover(&g.runs, extra);
    if json {
        let v: Vec<serde_json::Value> = found
            .iter()
            .map(|e| {
                serde_json::json!({
                    "name": e.name,
                    "dir": e.dir,
                    "train": e.lines[0],
                    "val": e.lines[1],
                    "test": e.lines[2],
                    "cable": e.meta.as_ref().map(|m| m.cable.clone()),
                    "length_m": e.meta.as_ref().map(|m| m.length_m),
                    "origin": e.meta.as_ref().map(|m| format!("{:?}", m.origin).to_lowercase()),
                })
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    if found.is_empty() {
        println!(
            "no datasets under {}",
            registry::datasets_dir(&g.runs).display()
        );
        return Ok(());
    }
    println!(
        "{:<24} {:>8} {:>7} {:>7}  {:<10} {:>8}  folder",
        "name", "train", "val", "test", "cable", "length"
    );
    for e in found {
        let n = |i: usize| {
            e.lines[i]
                .map(|n| n.to_string())
                .unwrap_or_else(|| "-".into())
        };
        let (cable, len) = match &e.meta {
            Some(m) => (m.cable.clone(), format!("{:.1} cm", m.length_m * 100.0)),
            None => ("?".into(), "?".into()),
        };
        println!(
            "{:<24} {:>8} {:>7} {:>7}  {:<10} {:>8}  {}",
            e.name,
            n(0),
            n(1),
            n(2),
            cable,
            len,
            e.dir.display()
        );
    }
    Ok(())
}

/// `dlo metric l3 A B`.
pub fn metric_l3(a: &Path, b: &Path, json: bool) -> Result<()> {
    let pa = crate::dataset::points::read_points(a)?;
    let pb = crate::dataset::points::read_points(b)?;
    let d = l3(&pa, &pb);
    if json {
        let v = serde_json::json!({ "a": a, "b": b, "points": pa.len(), "l3_m": d });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("{d:.9}");
    }
    Ok(())
}

/// Reads a dataset with context for the error message.
pub fn load_dataset(g: &Globals, arg: &str) -> Result<Dataset> {
    let dir = registry::resolve(arg, &g.runs);
    Dataset::load(&dir).with_context(|| format!("loading dataset {arg}"))
}

/// An error and its causes on one line, each cause once: many of the workbench's errors
/// already name their cause in their own message (`"{path}: {source}"`), which a plain
/// chain would print twice.
pub fn error_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if line.contains(&text) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&text);
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_cause_is_named_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file");
        let typed = crate::train::TrainError::Io {
            path: "runs/x/state.json".into(),
            source: io,
        };
        let e = anyhow::Error::from(typed).context("target 3");
        assert_eq!(error_line(&e), "target 3: runs/x/state.json: No such file");
        let plain = anyhow::anyhow!("inner").context("outer");
        assert_eq!(error_line(&plain), "outer: inner");
    }
}
