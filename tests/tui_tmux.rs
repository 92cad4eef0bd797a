//! End to end in a real terminal: `dlo` inside tmux, driven by `send-keys`, generates a tiny
//! dataset and trains on it, then quits and leaves the terminal restored. Needs tmux (the
//! CI script installs it).

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

struct Session(String);

impl Drop for Session {
    fn drop(&mut self) {
        let _ = Command::new("tmux")
            .args(["kill-session", "-t", &self.0])
            .output();
    }
}

fn tmux(args: &[&str]) -> String {
    let o = Command::new("tmux")
        .args(args)
        .output()
        .expect("tmux is needed for this test (apt-get install tmux; the CI script installs it)");
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn capture(s: &Session) -> String {
    tmux(&["capture-pane", "-p", "-t", &s.0])
}

fn keys(s: &Session, k: &[&str]) {
    let mut args = vec!["send-keys", "-t", s.0.as_str()];
    args.extend_from_slice(k);
    tmux(&args);
    std::thread::sleep(Duration::from_millis(150));
}

fn wait_for(s: &Session, what: &str, secs: u64) -> String {
    let start = Instant::now();
    loop {
        let c = capture(s);
        if c.contains(what) {
            return c;
        }
        assert!(
            start.elapsed() < Duration::from_secs(secs),
            "waited {secs} s for {what:?}; the screen:\n{c}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn generate_and_train_from_the_workbench_in_tmux() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let name = format!("dlo-e2e-{}", std::process::id());
    let cmd = format!(
        "{} --runs {}; echo DLO-EXITED-$?; sleep 60",
        env!("CARGO_BIN_EXE_dlo"),
        runs.display()
    );
    tmux(&[
        "new-session",
        "-d",
        "-s",
        &name,
        "-x",
        "110",
        "-y",
        "32",
        &cmd,
    ]);
    let s = Session(name);
    wait_for(&s, "1 Datasets", 20);
    wait_for(&s, "Press g to generate", 10);
    // Generate a tiny two-wire set: the form's second field is the scale.
    keys(&s, &["g"]);
    wait_for(&s, "Generate a dataset", 10);
    keys(&s, &["Down", "BSpace", "BSpace", "BSpace", "BSpace"]);
    keys(&s, &["0.003", "Enter"]);
    wait_for(&s, "[done] generate two-wire-50", 180);
    // Train one epoch on it: the sixth field is the epoch count.
    keys(&s, &["1"]);
    wait_for(&s, "two-wire-50-x0.003", 10);
    keys(&s, &["t"]);
    wait_for(&s, "Train on two-wire-50-x0.003", 10);
    keys(
        &s,
        &[
            "Down", "Down", "Down", "Down", "Down", "BSpace", "BSpace", "1", "Enter",
        ],
    );
    let screen = wait_for(&s, "[done] train MLP", 300);
    assert!(screen.contains("Jobs"), "{screen}");
    keys(&s, &["q"]);
    let after = wait_for(&s, "DLO-EXITED-0", 20);
    assert!(
        !after.contains("1 Datasets"),
        "the alternate screen is gone after quitting:\n{after}"
    );
    let ck = runs.join("checkpoints");
    let made: Vec<_> = std::fs::read_dir(&ck)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(made.len(), 1, "{made:?}");
    assert!(
        Path::new(&made[0]).join("model.safetensors").exists()
            && made[0].join("manifest.json").exists()
    );
}
