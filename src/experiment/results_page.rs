//! The results tables of `docs/results.md` and the README's results at a glance, generated
//! from the committed `experiments/measured/*/results.csv` (what `dlo sweep report` writes), so
//! that no number on those pages is copied by hand. `dlo docs results` writes them and
//! `dlo docs results --check` (run by the tests) fails when a committed page differs.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::paper;
use crate::model::ModelKind;

/// Where the measured sweeps are, under the repository's root.
pub const MEASURED: &str = "experiments/measured";

/// One row of a `results.csv`, by column name.
#[derive(Debug, Clone)]
pub struct Row(BTreeMap<String, String>);

impl Row {
    fn get(&self, k: &str) -> &str {
        self.0.get(k).map(String::as_str).unwrap_or("")
    }

    fn num(&self, k: &str) -> Option<f64> {
        self.get(k).parse().ok()
    }

    fn model(&self) -> Option<ModelKind> {
        self.get("model").parse().ok()
    }
}

/// A sweep's committed results.
#[derive(Debug, Clone)]
pub struct Sweep {
    /// Its folder's name under `experiments/measured/`.
    pub name: String,
    pub rows: Vec<Row>,
    /// Whether the folder has the sweep's `report.md`.
    pub has_report: bool,
    /// Whether `experiments/measured/<name>.toml` (its spec) exists.
    pub has_spec: bool,
}

/// A problem reading a results file, naming it and the line.
#[derive(Debug, thiserror::Error)]
pub enum PageError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}:{line}: {message}", path.display())]
    Csv {
        path: PathBuf,
        line: usize,
        message: String,
    },
}

/// Parses one `results.csv` (no quoted fields: the report writes none).
pub fn parse_csv(path: &Path, text: &str) -> Result<Vec<Row>, PageError> {
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .ok_or_else(|| PageError::Csv {
            path: path.into(),
            line: 1,
            message: "empty file: no header".into(),
        })?
        .split(',')
        .map(str::to_string)
        .collect();
    for need in ["cell", "kind", "model", "median_rel"] {
        if !header.iter().any(|h| h == need) {
            return Err(PageError::Csv {
                path: path.into(),
                line: 1,
                message: format!("no column {need:?} in the header"),
            });
        }
    }
    let mut rows = Vec::new();
    for (i, l) in lines.enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = l.split(',').collect();
        if f.len() != header.len() {
            return Err(PageError::Csv {
                path: path.into(),
                line: i + 2,
                message: format!("{} fields, the header has {}", f.len(), header.len()),
            });
        }
        rows.push(Row(header
            .iter()
            .cloned()
            .zip(f.iter().map(|s| s.to_string()))
            .collect()));
    }
    Ok(rows)
}

/// Every sweep under `root/experiments/measured/` with a `results.csv`, by name.
pub fn load(root: &Path) -> Result<Vec<Sweep>, PageError> {
    let dir = root.join(MEASURED);
    let rd = std::fs::read_dir(&dir).map_err(|source| PageError::Io {
        path: dir.clone(),
        source,
    })?;
    let mut out = Vec::new();
    for e in rd.flatten() {
        let csv = e.path().join("results.csv");
        if !csv.is_file() {
            continue;
        }
        let text = std::fs::read_to_string(&csv).map_err(|source| PageError::Io {
            path: csv.clone(),
            source,
        })?;
        let name = e.file_name().to_string_lossy().into_owned();
        out.push(Sweep {
            rows: parse_csv(&csv, &text)?,
            has_report: e.path().join("report.md").is_file(),
            has_spec: dir.join(format!("{name}.toml")).is_file(),
            name,
        });
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

fn pct(x: Option<f64>) -> String {
    x.map(|v| format!("{:.2}", 100.0 * v))
        .unwrap_or_else(|| "-".into())
}

fn paper_pct(x: Option<f64>) -> String {
    x.map(|v| format!("{v:.2}")).unwrap_or_else(|| "-".into())
}

fn mean_sd(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    let v = if xs.len() > 1 {
        xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (m, v.sqrt())
}

/// The cable length in cm a dataset name carries (`two-wire-45` -> 45); none for unions.
fn length_cm(name: &str) -> Option<u32> {
    if name.starts_with("union") {
        return None;
    }
    name.rsplit('-').next()?.parse().ok()
}

fn train_rows(s: &Sweep) -> impl Iterator<Item = &Row> {
    s.rows.iter().filter(|r| r.get("kind") == "train")
}

fn augment_label(a: &str) -> &str {
    match a {
        "zero-motion" => "zero-motion",
        _ => "none",
    }
}

/// The paper's median for a baseline cell.
fn paper_baseline(m: ModelKind, augment: &str) -> (Option<f64>, Option<f64>) {
    match paper::baseline(m) {
        Some((none, aug)) => {
            let (med, mean) = if augment == "zero-motion" { aug } else { none };
            (Some(med), Some(mean))
        }
        None => (None, None),
    }
}

/// A baseline cell's model, representation and augmentation, and its rows over the seeds.
type SeedGroup<'a> = ((String, String, String), Vec<&'a Row>);

/// A baseline sweep: each model and augmentation over its seeds.
fn baseline_table(s: &Sweep, md: &mut String) {
    let mut groups: Vec<SeedGroup> = Vec::new();
    for r in train_rows(s) {
        let key = (
            r.get("model").to_string(),
            r.get("representation").to_string(),
            r.get("augment").to_string(),
        );
        match groups.iter_mut().find(|(k, _)| *k == key) {
            Some((_, v)) => v.push(r),
            None => groups.push((key, vec![r])),
        }
    }
    let _ = writeln!(
        md,
        "| model | representation | augmentation | median % (mean ± sd over seeds) | per seed | paper | mean % | paper | epochs (best) per seed | precision |\n|---|---|---|---:|---|---:|---:|---:|---|---|"
    );
    for ((model, rep, aug), rows) in groups {
        let med: Vec<f64> = rows.iter().filter_map(|r| r.num("median_rel")).collect();
        let mean: Vec<f64> = rows.iter().filter_map(|r| r.num("mean_rel")).collect();
        let (m, sd) = mean_sd(&med);
        let kind = rows[0].model();
        let label = kind.map(|k| k.label().to_string()).unwrap_or(model);
        let (p_med, p_mean) = kind.map_or((None, None), |k| paper_baseline(k, &aug));
        let per_seed = rows
            .iter()
            .map(|r| format!("s{} {}", r.get("seed"), pct(r.num("median_rel"))))
            .collect::<Vec<_>>()
            .join(", ");
        let epochs = rows
            .iter()
            .map(|r| format!("{} ({})", r.get("epochs"), r.get("best_epoch")))
            .collect::<Vec<_>>()
            .join(", ");
        let _ = writeln!(
            md,
            "| {label} | {rep} | {} | {:.2} ± {:.2} | {per_seed} | {} | {} | {} | {epochs} | {} |",
            augment_label(&aug),
            100.0 * m,
            100.0 * sd,
            paper_pct(p_med),
            pct(Some(mean_sd(&mean).0)),
            paper_pct(p_mean),
            rows[0].get("precision"),
        );
    }
}

/// A length sweep: each model's training length against each test length.
fn length_table(s: &Sweep, md: &mut String) {
    let _ = writeln!(
        md,
        "| model | trained on | tested on | scaled to the test length | median % | paper | test samples |\n|---|---|---|---|---:|---:|---:|"
    );
    for r in train_rows(s) {
        let kind = r.model();
        let train = r.get("train_dataset");
        let test = r.get("eval_dataset");
        let scaled = r.get("scaled") == "true";
        let paper = match (kind, length_cm(test), length_cm(train)) {
            (Some(k), Some(te), Some(tr)) if te != 50 || tr != 50 => {
                paper::length(k, te, tr, scaled)
            }
            (Some(k), Some(50), Some(50)) => paper_baseline(k, r.get("augment")).0,
            _ => None,
        };
        let _ = writeln!(
            md,
            "| {} | {train} | {test} | {} | {} | {} | {} |",
            kind.map(|k| k.label()).unwrap_or("?"),
            if scaled { "yes" } else { "no" },
            pct(r.num("median_rel")),
            paper_pct(paper),
            r.get("samples"),
        );
    }
}

/// A transfer sweep: the two-wire model alone on each cable, and each target cable's fraction
/// from scratch and pretrained.
fn transfer_table(s: &Sweep, md: &mut String) {
    let _ = writeln!(
        md,
        "| model | trained on | fraction of its training split | start | tested on | median % | paper |\n|---|---|---:|---|---|---:|---:|"
    );
    for r in train_rows(s) {
        let kind = r.model();
        let train = r.get("train_dataset");
        let test = r.get("eval_dataset");
        let pretrained = r.get("pretrained") == "true";
        let fraction = r.num("fraction").unwrap_or(1.0);
        let paper = kind.and_then(|k| {
            if train.starts_with("two-wire") && test.starts_with("two-wire") {
                paper_baseline(k, r.get("augment")).0
            } else if train.starts_with("two-wire") {
                paper::transfer(k, test, None, false)
            } else {
                paper::transfer(k, test, Some(fraction), pretrained)
            }
        });
        let _ = writeln!(
            md,
            "| {} | {train} | {} % | {} | {test} | {} | {} |",
            kind.map(|k| k.label()).unwrap_or("?"),
            fmt_fraction(fraction),
            if pretrained {
                "pretrained on two-wire 50"
            } else {
                "from scratch"
            },
            pct(r.num("median_rel")),
            paper_pct(paper),
        );
    }
}

fn fmt_fraction(f: f64) -> String {
    let p = 100.0 * f;
    if (p - p.round()).abs() < 1e-9 {
        format!("{p:.0}")
    } else {
        format!("{p}")
    }
}

/// Any other sweep: its cells as they are.
fn generic_table(s: &Sweep, md: &mut String) {
    let _ = writeln!(
        md,
        "| cell | kind | model | evaluated on | median % |\n|---|---|---|---|---:|"
    );
    for r in &s.rows {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} |",
            r.get("cell"),
            r.get("kind"),
            r.get("model"),
            r.get("eval_dataset"),
            pct(r.num("median_rel")),
        );
    }
}

/// The generated part of `docs/results.md`: one table per measured sweep, beside the paper.
pub fn results_tables(sweeps: &[Sweep]) -> String {
    let mut md = String::new();
    let order = |n: &str| {
        ["baseline", "length", "transfer"]
            .iter()
            .position(|p| n.starts_with(p))
            .unwrap_or(3)
    };
    let mut sorted: Vec<&Sweep> = sweeps.iter().collect();
    sorted.sort_by(|a, b| (order(&a.name), &a.name).cmp(&(order(&b.name), &b.name)));
    for s in sorted {
        let _ = writeln!(md, "### `{}`\n", s.name);
        let mut links = Vec::new();
        if s.has_report {
            links.push(format!("[report](../{MEASURED}/{}/report.md)", s.name));
        }
        links.push(format!(
            "[results.csv](../{MEASURED}/{}/results.csv)",
            s.name
        ));
        if s.has_spec {
            links.push(format!("[spec](../{MEASURED}/{}.toml)", s.name));
        }
        let _ = writeln!(md, "{}.\n", links.join(", "));
        match order(&s.name) {
            0 => baseline_table(s, &mut md),
            1 => length_table(s, &mut md),
            2 => transfer_table(s, &mut md),
            _ => generic_table(s, &mut md),
        }
        md.push('\n');
    }
    md
}

/// The README's results at a glance: each model's two-wire 50 baseline with and without the
/// zero-motion augmentation (mean over the baseline sweeps' seeds) beside the paper.
pub fn glance_table(sweeps: &[Sweep]) -> String {
    let mut cells: BTreeMap<(usize, String), Vec<f64>> = BTreeMap::new();
    let mut seeds: BTreeMap<usize, usize> = BTreeMap::new();
    let models = [
        ModelKind::Mlp,
        ModelKind::Jacmlp,
        ModelKind::Transformer,
        ModelKind::Inbilstm,
    ];
    for s in sweeps.iter().filter(|s| s.name.starts_with("baseline")) {
        for r in train_rows(s) {
            let Some(i) = r.model().and_then(|k| models.iter().position(|m| *m == k)) else {
                continue;
            };
            if let Some(v) = r.num("median_rel") {
                cells
                    .entry((i, augment_label(r.get("augment")).to_string()))
                    .or_default()
                    .push(v);
            }
        }
    }
    for ((i, _), v) in &cells {
        let e = seeds.entry(*i).or_default();
        *e = (*e).max(v.len());
    }
    let mut md = String::from(
        "| model | no augmentation: ours | paper | zero-motion: ours | paper | seeds |\n|---|---:|---:|---:|---:|---:|\n",
    );
    for (i, m) in models.iter().enumerate() {
        let get = |aug: &str| cells.get(&(i, aug.to_string())).map(|v| mean_sd(v).0);
        let (p_none, p_aug) = (
            paper_baseline(*m, "none").0,
            paper_baseline(*m, "zero-motion").0,
        );
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} |",
            m.label(),
            pct(get("none")),
            paper_pct(p_none),
            pct(get("zero-motion")),
            paper_pct(p_aug),
            seeds.get(&i).copied().unwrap_or(0),
        );
    }
    md
}

/// The markers around a generated block in a committed page.
pub fn markers(name: &str) -> (String, String) {
    (
        format!("<!-- begin generated: {name} (dlo docs results) -->"),
        format!("<!-- end generated: {name} -->"),
    )
}

/// `page` with the block between `name`'s markers replaced by `body`; an error names the
/// missing marker.
pub fn splice(page: &str, name: &str, body: &str) -> Result<String, String> {
    let (begin, end) = markers(name);
    let b = page
        .find(&begin)
        .ok_or_else(|| format!("no marker {begin:?}"))?;
    let e = page[b..]
        .find(&end)
        .map(|e| b + e)
        .ok_or_else(|| format!("no marker {end:?} after {begin:?}"))?;
    Ok(format!("{}{begin}\n{}{}", &page[..b], body, &page[e..]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_row_with_too_few_fields_is_named_by_line() {
        let e = parse_csv(
            Path::new("x/results.csv"),
            "cell,kind,model,median_rel\na,train,mlp,0.1\nb,train\n",
        )
        .unwrap_err();
        assert_eq!(e.to_string(), "x/results.csv:3: 2 fields, the header has 4");
    }

    #[test]
    fn splice_replaces_only_the_block() {
        let (b, e) = markers("t");
        let page = format!("head\n{b}\nold\n{e}\ntail\n");
        assert_eq!(
            splice(&page, "t", "new\n").unwrap(),
            format!("head\n{b}\nnew\n{e}\ntail\n")
        );
        assert!(
            splice("no markers", "t", "x")
                .unwrap_err()
                .contains("no marker")
        );
    }

    #[test]
    fn the_glance_table_is_the_mean_over_seeds_beside_the_paper() {
        let csv = "cell,kind,model,augment,seed,median_rel\n\
                   a,train,mlp,zero-motion,0,0.17\n\
                   b,train,mlp,zero-motion,1,0.18\n\
                   c,train,mlp,none,0,0.21\n";
        let s = Sweep {
            name: "baseline-x".into(),
            rows: parse_csv(Path::new("r.csv"), csv).unwrap(),
            has_report: false,
            has_spec: false,
        };
        let t = glance_table(&[s]);
        assert!(
            t.contains("| MLP | 21.00 | 19.13 | 17.50 | 17.08 | 2 |"),
            "{t}"
        );
    }
}
