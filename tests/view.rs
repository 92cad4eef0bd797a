//! `dlo view`: the web viewer is served with the recording, and bad inputs get one line.

mod common;

use std::io::{Read, Write};
use std::os::unix::process::CommandExt;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn dlo() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dlo"))
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// `GET /` on a local port: the status line and the body, once it answers.
fn get(port: u16) -> Option<String> {
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    s.write_all(b"GET / HTTP/1.0\r\nHost: localhost\r\n\r\n")
        .ok()?;
    let mut out = String::new();
    s.read_to_string(&mut out).ok()?;
    Some(out)
}

#[test]
fn view_web_serves_the_viewer_and_the_recording() {
    let ds = common::tiny_dataset();
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("samples.rrd");
    let out = dlo()
        .args([
            "record",
            "dataset",
            ds.dir.to_str().unwrap(),
            "--samples",
            "2",
            "--rrd",
        ])
        .arg(&rrd)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (web, grpc) = (free_port(), free_port());
    let mut child = dlo()
        .args(["view", "--web", "--web-port", &web.to_string()])
        .args(["--grpc-port", &grpc.to_string()])
        .arg(&rrd)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0)
        .spawn()
        .unwrap();
    let pid = child.id();
    let stop = || {
        let _ = Command::new("kill")
            .args(["--", &format!("-{pid}")])
            .status();
    };
    let deadline = Instant::now() + Duration::from_secs(60);
    let page = loop {
        if let Some(p) = get(web).filter(|p| p.starts_with("HTTP/1.") && p.contains(" 200")) {
            break p;
        }
        if Instant::now() > deadline || child.try_wait().unwrap().is_some() {
            stop();
            let mut err = String::new();
            child
                .stderr
                .take()
                .unwrap()
                .read_to_string(&mut err)
                .unwrap();
            panic!("the web viewer never answered on port {web}: {err}");
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    // The recording's gRPC server listens too.
    let grpc_open = std::net::TcpStream::connect(("127.0.0.1", grpc)).is_ok();
    stop();
    let _ = child.wait();
    let mut printed = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut printed)
        .unwrap();
    assert!(
        page.to_lowercase().contains("<html") && page.contains("Rerun"),
        "{page:.300}"
    );
    assert!(grpc_open, "no gRPC server on {grpc}");
    let url =
        format!("http://localhost:{web}/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A{grpc}%2Fproxy");
    assert!(printed.contains(&url), "{printed}");
    assert!(
        printed.contains(&format!(
            "ssh -N -L {web}:localhost:{web} -L {grpc}:localhost:{grpc} "
        )),
        "{printed}"
    );
}

#[test]
fn view_refuses_what_it_cannot_show_in_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nothing.rrd");
    let text = dir.path().join("notes.txt");
    std::fs::write(&text, "hello").unwrap();
    let fake = dir.path().join("samples.rrd");
    std::fs::write(&fake, "x").unwrap();
    for (args, env, want) in [
        (vec![missing.to_str().unwrap()], None, "no such recording"),
        (vec![text.to_str().unwrap()], None, "not a Rerun recording"),
        (
            vec!["--web", fake.to_str().unwrap()],
            Some("/nonexistent/rerun"),
            "pip install rerun-sdk==0.36.3",
        ),
    ] {
        let mut c = dlo();
        c.arg("view").args(&args);
        if let Some(e) = env {
            c.env("DLO_RERUN", e);
        }
        let out = c.output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
}

/// Whether process `pid` is gone or a zombie (which a machine whose init does not reap keeps).
fn ended(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(_) => true,
        Ok(stat) => {
            let state = stat.rsplit_once(") ").map(|(_, r)| &r[..1]);
            matches!(state, Some("Z" | "X"))
        }
    }
}

/// `dlo view` ended by SIGTERM, SIGINT or SIGHUP (an SSH connection that drops) leaves none of
/// its children running: neither the viewer it started nor the helper that one started in turn
/// (as the `rerun` script starts the viewer's binary). A stand-in viewer (`DLO_RERUN`) records
/// both pids.
#[test]
fn view_ended_by_a_signal_ends_the_viewer_and_its_helpers() {
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("x.rrd");
    std::fs::write(&rrd, b"not read by the stand-in").unwrap();
    let fake = dir.path().join("fake-rerun");
    std::fs::write(
        &fake,
        "#!/bin/sh\nsleep 300 &\necho $! > \"$PIDS.helper\"\necho $$ > \"$PIDS.viewer\"\nwait\n",
    )
    .unwrap();
    std::fs::set_permissions(&fake, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    for (name, sig) in [("TERM", 15), ("INT", 2), ("HUP", 1)] {
        let pids = dir.path().join(format!("pids-{name}"));
        let read = |what: &str| -> Option<u32> {
            std::fs::read_to_string(format!("{}.{what}", pids.display()))
                .ok()?
                .trim()
                .parse()
                .ok()
        };
        let mut child = dlo()
            .args(["view", "--web"])
            .arg(&rrd)
            .env("DLO_RERUN", &fake)
            .env("PIDS", &pids)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(30);
        let (viewer, helper) = loop {
            if let (Some(v), Some(h)) = (read("viewer"), read("helper")) {
                break (v, h);
            }
            assert!(
                Instant::now() < deadline,
                "SIG{name}: the stand-in viewer did not start"
            );
            std::thread::sleep(Duration::from_millis(50));
        };
        let status = Command::new("kill")
            .args([&format!("-{sig}"), &child.id().to_string()])
            .status()
            .unwrap();
        assert!(status.success());
        let exit = child.wait().unwrap();
        assert!(!exit.success(), "SIG{name}: dlo view exited successfully");
        let deadline = Instant::now() + Duration::from_secs(10);
        while !(ended(viewer) && ended(helper)) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(50));
        }
        let left: Vec<String> = [("viewer", viewer), ("helper", helper)]
            .iter()
            .filter(|(_, p)| !ended(*p))
            .map(|(w, p)| format!("{w} {p}"))
            .collect();
        for (_, p) in [("viewer", viewer), ("helper", helper)] {
            let _ = Command::new("kill").args(["-9", &p.to_string()]).status();
        }
        assert!(
            left.is_empty(),
            "SIG{name}: still running after dlo view ended: {}",
            left.join(", ")
        );
    }
}
