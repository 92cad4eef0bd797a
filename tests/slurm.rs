//! Sweeps on a real single-node Slurm (`scripts/test` starts one with `.ci/slurm-up`): an
//! array of `--quick` cells gives the same numbers as a local run, and a cell killed on the
//! cluster is picked up by `--missing`.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

fn dlo(runs: &Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_dlo"))
        .arg("--runs")
        .arg(runs)
        .args(args)
        .output()
        .expect("run dlo")
}

fn ok(o: std::process::Output) -> String {
    assert!(
        o.status.success(),
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn squeue(job: &str) -> String {
    String::from_utf8_lossy(
        &Command::new("squeue")
            .args(["-h", "-r", "-o", "%i %T", "-j", job])
            .output()
            .expect("squeue")
            .stdout,
    )
    .into_owned()
}

fn wait_all_done(runs: &Path, name: &str, cells: usize, secs: u64) {
    let start = Instant::now();
    loop {
        let s = ok(dlo(runs, &["sweep", "status", name]));
        if s.contains(&format!("{cells} done")) {
            return;
        }
        assert!(
            start.elapsed() < Duration::from_secs(secs),
            "not done after {secs} s:\n{s}"
        );
        std::thread::sleep(Duration::from_secs(1));
    }
}

/// results.csv without the timing column.
fn numbers(runs: &Path, name: &str) -> Vec<String> {
    let csv =
        std::fs::read_to_string(runs.join("experiments").join(name).join("results.csv")).unwrap();
    let head: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let drop = head.iter().position(|h| *h == "train_seconds").unwrap();
    csv.lines()
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| *i != drop)
                .map(|(_, v)| v)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

fn job_ids(runs: &Path, name: &str) -> Vec<String> {
    let t = std::fs::read_to_string(runs.join("experiments").join(name).join("slurm/jobs.json"))
        .unwrap();
    let v: serde_json::Value = serde_json::from_str(&t).unwrap();
    v.as_array()
        .unwrap()
        .iter()
        .map(|s| s["job_id"].as_str().unwrap().to_string())
        .collect()
}

/// Needs a running Slurm, so it is ignored by a plain `cargo test`: `scripts/test` (the
/// README's test command, which CI runs) starts one and then runs it with `--ignored`. Run
/// explicitly without a Slurm, it fails rather than passing without having run.
#[test]
#[ignore = "needs a local Slurm: scripts/test starts one and runs this test"]
fn slurm_arrays_match_a_local_run_and_missing_cells_are_resubmitted() {
    assert_eq!(
        std::env::var("DLO_SLURM").as_deref(),
        Ok("1"),
        "no test Slurm: run .ci/slurm-up and set DLO_SLURM=1 (scripts/test does)"
    );
    let sinfo = Command::new("sinfo")
        .args(["-h", "-o", "%T"])
        .output()
        .expect("sinfo: Slurm's client tools are not on PATH");
    assert!(
        sinfo.status.success() && !sinfo.stdout.is_empty(),
        "sinfo finds no Slurm node: {}",
        String::from_utf8_lossy(&sinfo.stderr)
    );
    let dir = tempfile::tempdir_in(std::env::temp_dir()).unwrap();
    let spec = dir.path().join("sl.toml");
    std::fs::write(
        &spec,
        "name = \"sl\"\nkind = \"baseline\"\nmodels = [\"mlp\", \"jacmlp\"]\n",
    )
    .unwrap();
    let spec = spec.to_str().unwrap();
    let (local, cluster) = (dir.path().join("local"), dir.path().join("cluster"));
    ok(dlo(&local, &["sweep", "run", spec, "--quick", "--quiet"]));
    let dry = ok(dlo(
        &cluster,
        &["sweep", "submit", spec, "--slurm", "--quick", "--dry-run"],
    ));
    assert!(
        dry.contains("#SBATCH --array=0,1,2,3")
            && dry.contains("sweep cell")
            && dry.contains("$SLURM_ARRAY_TASK_ID"),
        "{dry}"
    );
    let out = ok(dlo(
        &cluster,
        &["sweep", "submit", spec, "--slurm", "--quick"],
    ));
    assert!(out.contains("submitted job"), "{out}");
    wait_all_done(&cluster, "sl", 4, 600);
    ok(dlo(&cluster, &["sweep", "report", "sl"]));
    assert_eq!(
        numbers(&cluster, "sl"),
        numbers(&local, "sl"),
        "the cluster's numbers equal the local run's"
    );
    assert!(
        ok(dlo(
            &cluster,
            &["sweep", "submit", spec, "--slurm", "--quick", "--missing"]
        ))
        .contains("nothing to submit")
    );

    // Kill a cell while it runs on the cluster; --missing resubmits exactly that one.
    let spec2 = dir.path().join("sl2.toml");
    std::fs::write(
        &spec2,
        "name = \"sl2\"\nkind = \"baseline\"\nmodels = [\"transformer\"]\n",
    )
    .unwrap();
    let spec2 = spec2.to_str().unwrap();
    ok(dlo(
        &cluster,
        &["sweep", "submit", spec2, "--slurm", "--quick"],
    ));
    let job = job_ids(&cluster, "sl2")[0].clone();
    let start = Instant::now();
    let victim = loop {
        let q = squeue(&job);
        if let Some(line) = q.lines().find(|l| l.ends_with("RUNNING")) {
            break line.split_whitespace().next().unwrap().to_string();
        }
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "no task ran: {q}"
        );
        std::thread::sleep(Duration::from_millis(300));
    };
    std::thread::sleep(Duration::from_millis(500));
    Command::new("scancel")
        .args(["--signal=KILL", &victim])
        .status()
        .unwrap();
    let start = Instant::now();
    while !squeue(&job).trim().is_empty() {
        assert!(
            start.elapsed() < Duration::from_secs(600),
            "the array did not end"
        );
        std::thread::sleep(Duration::from_secs(1));
    }
    let status = ok(dlo(&cluster, &["sweep", "status", "sl2"]));
    assert!(
        !status.contains("2 done"),
        "the killed cell is not done: {status}"
    );
    let out = ok(dlo(
        &cluster,
        &["sweep", "submit", spec2, "--slurm", "--quick", "--missing"],
    ));
    assert!(out.contains("1 cells"), "only the killed cell: {out}");
    wait_all_done(&cluster, "sl2", 2, 600);
}
