//! Sweeps: a `--quick` run of every kind completes and reports every cell; a sweep killed
//! mid-run resumes without redoing its done cells, and its report sums a resumed cell's
//! training time; the figures are SVG with PNG twins, naming their series.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn dlo(runs: &Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_dlo"))
        .arg("--runs")
        .arg(runs)
        .args(args)
        .output()
        .expect("run dlo")
}

fn write_spec(dir: &Path, name: &str, body: &str) -> String {
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, format!("name = \"{name}\"\n{body}")).unwrap();
    p.to_str().unwrap().to_string()
}

fn cells(runs: &Path, name: &str) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(runs.join("experiments").join(name).join("cells"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

fn assert_report_has_all_cells(runs: &Path, name: &str, expected: usize) -> String {
    let sweep = runs.join("experiments").join(name);
    let md = std::fs::read_to_string(sweep.join("report.md")).unwrap();
    let ids = cells(runs, name);
    assert_eq!(ids.len(), expected, "{name}: {ids:?}");
    for id in &ids {
        assert!(
            sweep.join("cells").join(id).join("done").exists(),
            "{name}: {id} not done"
        );
        assert!(
            md.contains(&format!("| `{id}` | Done |")),
            "{name}: {id} missing from the report"
        );
    }
    assert!(md.contains("Quick run"), "the report says it was quick");
    // report.json holds the tables report.md shows, each with a row per line there.
    let tables = dlo::experiment::report::read_tables(&sweep).unwrap();
    assert!(!tables.is_empty(), "{name}: no tables in report.json");
    for t in &tables {
        assert!(
            md.contains(&format!("## {}", t.title)),
            "{name}: {}",
            t.title
        );
        for r in &t.rows {
            assert_eq!(r.len(), t.header.len(), "{name}: {r:?}");
            assert!(
                md.contains(&format!("| {} |", r.join(" | "))),
                "{name}: {r:?}"
            );
        }
    }
    let csv = std::fs::read_to_string(sweep.join("results.csv")).unwrap();
    assert!(csv.lines().count() > 1);
    md
}

/// The figure is SVG naming each of `texts` (series in its legend, panel titles), with a PNG
/// twin of the same size.
fn assert_svg(path: &Path, texts: &[&str]) {
    let s = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        s.starts_with("<svg") && s.trim_end().ends_with("</svg>"),
        "{}",
        path.display()
    );
    let found: Vec<String> = s
        .split("<text")
        .skip(1)
        .filter_map(|t| Some(t[t.find('>')? + 1..t.find("</text>")?].trim().to_string()))
        .collect();
    for t in texts {
        assert!(
            found.iter().any(|x| x == t),
            "{}: {t} missing from {found:?}",
            path.display()
        );
    }
    let png = std::fs::read(path.with_extension("png")).unwrap();
    assert_eq!(&png[1..4], b"PNG", "{}: PNG twin", path.display());
    // Width and height in the IHDR chunk, as in the SVG's header.
    let (w, h) = (
        u32::from_be_bytes(png[16..20].try_into().unwrap()),
        u32::from_be_bytes(png[20..24].try_into().unwrap()),
    );
    assert!(
        s.contains(&format!("width=\"{w}\" height=\"{h}\"")),
        "{}: the twins differ in size ({w}x{h})",
        path.display()
    );
}

#[test]
fn quick_sweeps_of_every_kind_complete_with_reports_and_figures() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let specs = dir.path();
    let kinds = [
        (
            "length",
            "kind = \"length\"\nmodels = [\"mlp\", \"jacmlp\"]\ntrain_sets = [\"two-wire-50\", \"two-wire-40\"]\ntest_sets = [\"two-wire-40\", \"two-wire-50\"]\nunion = true\n",
            6,
        ),
        (
            "transfer",
            "kind = \"transfer\"\nmodels = [\"mlp\"]\ntargets = [\"braided-50\"]\nfractions = [1.0, 0.1]\n",
            5,
        ),
        (
            "timing",
            "kind = \"timing\"\nmodels = [\"mlp\", \"transformer\", \"jacmlp\", \"inbilstm\"]\n[budget]\nprecision = \"bf16\"\n",
            4,
        ),
        ("planning", "kind = \"planning\"\nmodels = [\"mlp\"]\n", 2),
    ];
    for (name, body, n) in kinds {
        let spec = write_spec(specs, name, body);
        let o = dlo(
            &runs,
            &["sweep", "run", &spec, "--quick", "--quiet", "--jobs", "2"],
        );
        assert!(
            o.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let md = assert_report_has_all_cells(&runs, name, n);
        let fig = |f: &str| runs.join("experiments").join(name).join("figures").join(f);
        match name {
            "length" => {
                assert!(md.contains("| two-wire-40 | two-wire-50, scaled |"), "{md}");
                assert!(md.contains("union-two-wire-50+two-wire-40"));
                assert_svg(
                    &fig("length_generalisation.svg"),
                    &[
                        "MLP",
                        "JacMLP",
                        "trained on two-wire-40",
                        "trained on two-wire-50, scaled",
                        "test cable length [cm]",
                    ],
                );
            }
            "transfer" => {
                assert!(
                    md.contains("## Transfer to `braided-50`") && md.contains("only two-wire-50")
                );
                assert_svg(
                    &fig("transfer.svg"),
                    &[
                        "to braided-50",
                        "MLP scratch",
                        "MLP pretrained",
                        "MLP only two-wire-50",
                    ],
                );
                assert!(md.contains("[transfer](figures/transfer.svg)"), "{md}");
                // A figure of an older layout goes when the report is written again; the
                // current ones and other files stay.
                let stale = fig("transfer_braided-50.svg");
                std::fs::write(&stale, "<svg/>").unwrap();
                std::fs::write(fig("notes.txt"), "mine").unwrap();
                let o = dlo(&runs, &["sweep", "report", name]);
                assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
                assert!(!stale.exists() && fig("transfer.png").exists());
                assert!(fig("notes.txt").exists());
            }
            "timing" => {
                assert!(
                    md.contains("| MLP |") && md.contains("(5)"),
                    "the paper's figure next to ours: {md}"
                );
                assert_svg(
                    &fig("inference_time.svg"),
                    // Timed in the budget's precision, and labelled so.
                    &[
                        "MLP (bf16)",
                        "Transformer (bf16)",
                        "JacMLP (bf16)",
                        "IN-biLSTM (bf16)",
                    ],
                );
            }
            "planning" => assert!(md.contains("| MLP | 2 |"), "{md}"),
            _ => unreachable!(),
        }
        let status = dlo(&runs, &["sweep", "status", name]);
        assert!(String::from_utf8_lossy(&status.stdout).contains(&format!("{n} done")));
        // The same as JSON.
        let status = dlo(&runs, &["sweep", "status", name, "--json"]);
        let v: serde_json::Value = serde_json::from_slice(&status.stdout).unwrap();
        assert_eq!(v["sweep"], name);
        assert_eq!(v["counts"]["done"], n, "{v}");
        assert_eq!(v["cells"].as_array().unwrap().len(), n);
        assert!(
            v["cells"]
                .as_array()
                .unwrap()
                .iter()
                .all(|c| c["state"] == "done")
        );
        // Provenance: each train cell's results name the commit, the data's hash, the CPU,
        // the product path and the threads.
        let csv = std::fs::read_to_string(runs.join("experiments").join(name).join("results.csv"))
            .unwrap();
        let head: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        let col = |c: &str| head.iter().position(|h| *h == c).unwrap();
        for l in csv
            .lines()
            .skip(1)
            .filter(|l| l.split(',').nth(1) == Some("train"))
        {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), head.len(), "{l}");
            assert!(!f[col("git_commit")].is_empty(), "{l}");
            let hash = f[col("dataset_sha256")];
            assert!(
                hash.len() == 64 && hash.chars().all(|c| c.is_ascii_hexdigit()),
                "{l}"
            );
            assert!(
                !f[col("cpu")].is_empty() && f[col("product_path")].contains("products"),
                "{l}"
            );
            assert!(f[col("threads")].parse::<usize>().unwrap() >= 1, "{l}");
        }
    }
}

#[test]
fn a_killed_sweep_resumes_without_redoing_done_cells() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let spec = write_spec(
        dir.path(),
        "base",
        "kind = \"baseline\"\nmodels = [\"mlp\", \"jacmlp\", \"transformer\"]\n",
    );
    let mut child = Command::new(env!("CARGO_BIN_EXE_dlo"))
        .arg("--runs")
        .arg(&runs)
        .args(["sweep", "run", &spec, "--quick", "--quiet"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Kill it once two cells are done (and before all six are).
    let cells_dir = runs.join("experiments/base/cells");
    let start = Instant::now();
    let done = |d: &Path| {
        std::fs::read_dir(d)
            .map(|rd| {
                rd.filter(|e| e.as_ref().unwrap().path().join("done").exists())
                    .count()
            })
            .unwrap_or(0)
    };
    while done(&cells_dir) < 2 {
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "no cell finished"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the sweep ended before it could be killed"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    child.kill().unwrap();
    let _ = child.wait();
    let before: Vec<(String, std::time::SystemTime, String)> = std::fs::read_dir(&cells_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("done").exists())
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::metadata(p.join("done"))
                    .unwrap()
                    .modified()
                    .unwrap(),
                std::fs::read_to_string(p.join("result.json")).unwrap(),
            )
        })
        .collect();
    assert!(
        before.len() >= 2 && before.len() < 6,
        "killed mid-sweep: {} done",
        before.len()
    );
    let status =
        String::from_utf8_lossy(&dlo(&runs, &["sweep", "status", "base"]).stdout).into_owned();
    assert!(
        status.contains("done") && (status.contains("interrupted") || status.contains("pending")),
        "{status}"
    );
    // The spec file names the sweep as well as its name does.
    let by_file =
        String::from_utf8_lossy(&dlo(&runs, &["sweep", "status", &spec]).stdout).into_owned();
    assert_eq!(by_file, status);
    let o = dlo(&runs, &["sweep", "run", &spec, "--quick", "--quiet"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains(&format!("{} were done before", before.len()))
    );
    for (id, mtime, result) in &before {
        let p = cells_dir.join(id);
        assert_eq!(
            std::fs::metadata(p.join("done"))
                .unwrap()
                .modified()
                .unwrap(),
            *mtime,
            "{id} was redone"
        );
        assert_eq!(
            &std::fs::read_to_string(p.join("result.json")).unwrap(),
            result
        );
    }
    let md = assert_report_has_all_cells(&runs, "base", 6);
    assert!(md.contains("| MLP | rotmat/end-pose/points |"));
    assert_svg(
        &runs.join("experiments/base/figures/relative_error_by_model.svg"),
        &[
            "no augmentation",
            "zero-motion augmentation",
            "MLP",
            "JacMLP",
        ],
    );
    // The figures are in the sweep's recording too.
    assert!(runs.join("experiments/base/sweep.rrd").exists());
    // Its layout: one bar chart per figure.
    let all = std::process::Command::new("rerun")
        .args(["rrd", "print", "-vvv"])
        .arg(runs.join("experiments/base/sweep.rrd"))
        .output()
        .expect("the rerun tool (pip install rerun-sdk==0.36.3)");
    let all = String::from_utf8_lossy(&all.stdout);
    assert!(
        all.contains("/viewport") && all.contains("BarChart"),
        "no sweep layout"
    );
    // A different spec under the same name is refused.
    let other = write_spec(
        dir.path(),
        "base",
        "kind = \"baseline\"\nmodels = [\"mlp\"]\n",
    );
    let o = dlo(&runs, &["sweep", "run", &other, "--quick"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("another spec"));
}

/// A cell's training time in the report and in results.csv is its training summed over every
/// resumed part (the checkpoint's resume state), not the wall time of its last run, which the
/// report gives beside it.
#[test]
fn the_report_sums_a_resumed_cells_training_time() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let spec = write_spec(
        dir.path(),
        "resumed",
        "kind = \"baseline\"\nmodels = [\"mlp\"]\naugment = [\"none\"]\n",
    );
    let o = dlo(&runs, &["sweep", "run", &spec, "--quick", "--quiet"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let id = cells(&runs, "resumed").pop().unwrap();
    let sweep = runs.join("experiments/resumed");
    // As if an earlier part of the training had run 4321.4 s before an interruption.
    let state = sweep
        .join("cells")
        .join(&id)
        .join("checkpoint/resume/state.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&state).unwrap()).unwrap();
    let last_run = v["trained_s"].as_f64().unwrap();
    assert!(last_run < 600.0, "a quick cell trains {last_run} s");
    v["trained_s"] = serde_json::json!(4321.4);
    std::fs::write(&state, serde_json::to_string(&v).unwrap()).unwrap();
    let o = dlo(&runs, &["sweep", "report", "resumed"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(sweep.join("report.md")).unwrap();
    let row = md
        .lines()
        .find(|l| l.starts_with(&format!("| `{id}` | Done |")))
        .unwrap();
    let cols: Vec<&str> = row.split('|').map(str::trim).collect();
    // | cell | state | epochs | stopped | precision | samples | training s | cell s |
    assert_eq!(cols[7], "4321", "{row}");
    let cell_s: f64 = cols[8].parse().unwrap();
    assert!(cell_s < 600.0, "{row}");
    let csv = std::fs::read_to_string(sweep.join("results.csv")).unwrap();
    let head: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let at = head.iter().position(|h| *h == "train_seconds").unwrap();
    for l in csv.lines().skip(1) {
        assert_eq!(l.split(',').nth(at), Some("4321.4"), "{l}");
    }
}
