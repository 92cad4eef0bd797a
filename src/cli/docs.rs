//! `dlo docs results`: the generated blocks of `docs/results.md` and `README.md`.

use std::path::Path;

use anyhow::{Context, Result, bail};

use crate::experiment::results_page::{self, glance_table, results_tables, splice};

/// The committed pages and the blocks generated into each: (file, block name, body).
fn blocks(root: &Path, commands: &str) -> Result<Vec<(&'static str, &'static str, String)>> {
    let sweeps = results_page::load(root)?;
    Ok(vec![
        ("docs/results.md", "results", results_tables(&sweeps)),
        ("README.md", "results-at-a-glance", glance_table(&sweeps)),
        ("README.md", "commands", commands.to_string()),
    ])
}

/// Writes the generated blocks into the pages under `root`, or with `check` only compares
/// them and fails naming the first page and line that differ.
pub fn results(root: &Path, commands: &str, check: bool) -> Result<()> {
    let mut pages: Vec<(&str, String, String)> = Vec::new();
    for (file, name, body) in blocks(root, commands)? {
        let path = root.join(file);
        let i = match pages.iter().position(|(f, _, _)| *f == file) {
            Some(i) => i,
            None => {
                let text = std::fs::read_to_string(&path)
                    .with_context(|| format!("reading {}", path.display()))?;
                pages.push((file, text.clone(), text));
                pages.len() - 1
            }
        };
        pages[i].2 = splice(&pages[i].2, name, &body)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    }
    let mut stale = Vec::new();
    for (file, old, new) in &pages {
        if old == new {
            continue;
        }
        let path = root.join(file);
        if check {
            let line = old
                .lines()
                .zip(new.lines())
                .position(|(a, b)| a != b)
                .unwrap_or_else(|| old.lines().count().min(new.lines().count()))
                + 1;
            stale.push(format!(
                "{}:{line}: differs from what `dlo docs results` generates from {}/*/results.csv",
                path.display(),
                results_page::MEASURED
            ));
        } else {
            crate::fsutil::write_atomic_bytes(&path, new.as_bytes())
                .with_context(|| format!("writing {}", path.display()))?;
            println!("wrote {}", path.display());
        }
    }
    if !stale.is_empty() {
        bail!("{} (run `dlo docs results` and commit)", stale.join("; "));
    }
    if check {
        println!(
            "docs/results.md and README.md match {}",
            results_page::MEASURED
        );
    }
    Ok(())
}
