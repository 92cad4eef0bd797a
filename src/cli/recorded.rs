//! `dlo dataset fetch`, `dlo dataset import`, `dlo dataset compare`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use super::Globals;
use crate::dataset::recorded::{self, Installed, Source};
use crate::dataset::registry;

fn report(i: &Installed) {
    for line in recorded::summary(i) {
        println!("{line}");
    }
}

/// `dlo dataset fetch paper`: downloads the authors' archive (resuming a broken download),
/// then installs its sets.
pub fn fetch(g: &Globals, what: &str, only: &[String], force: bool, quiet: bool) -> Result<()> {
    if what != "paper" {
        bail!(
            "dataset fetch {what:?}: the only published archive known is `paper` (the authors' recordings)"
        );
    }
    let bar = (!quiet).then(|| {
        let b = indicatif::ProgressBar::new(0);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{msg} {bar:30} {bytes}/{total_bytes} {bytes_per_sec} {eta} left",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b.set_message("downloading");
        b
    });
    let res = recorded::fetch_paper(&g.runs, only, force, &mut |done, total| {
        if let Some(b) = &bar {
            if let Some(t) = total {
                b.set_length(t);
            }
            b.set_position(done);
        }
    });
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let f = res?;
    if f.already_downloaded {
        println!("{}: already downloaded", f.archive.display());
    } else {
        println!("downloaded {} to {}", f.url, f.archive.display());
    }
    report(&f.installed);
    Ok(())
}

/// `dlo dataset import ARCHIVE|DIR`: the same from an archive or a folder copied by hand.
pub fn import(g: &Globals, path: &Path, only: &[String], force: bool) -> Result<()> {
    let source = if path.is_dir() {
        Source::Folder(path.to_path_buf())
    } else if path.is_file() {
        Source::Archive(path.to_path_buf())
    } else {
        bail!("{}: no such archive or folder", path.display());
    };
    let i = recorded::install(&source, &registry::datasets_dir(&g.runs), only, force)?;
    report(&i);
    Ok(())
}

/// `dlo dataset compare A B`.
pub fn compare(g: &Globals, a: &str, b: &str, json: bool, figure: Option<&PathBuf>) -> Result<()> {
    let da = super::load_dataset(g, a)?;
    let db = super::load_dataset(g, b)?;
    let c = crate::dataset::compare::compare(&da, &db);
    if let Some(f) = figure {
        let (svg, png) = crate::dataset::compare::figure(&c)?;
        let svg_path = f.with_extension("svg");
        let png_path = f.with_extension("png");
        if let Some(d) = svg_path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
        }
        crate::fsutil::write_atomic_bytes(&svg_path, svg.as_bytes())
            .with_context(|| format!("writing {}", svg_path.display()))?;
        crate::fsutil::write_atomic_bytes(&png_path, &png)
            .with_context(|| format!("writing {}", png_path.display()))?;
        eprintln!("figure: {} ({})", svg_path.display(), png_path.display());
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&c)?);
    } else {
        print!("{}", c.render());
    }
    Ok(())
}
