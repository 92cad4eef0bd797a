//! Child processes that end when `dlo` ends.
//!
//! A program `dlo` starts and does not wait for (the Rerun viewer of `dlo view` and of the
//! TUI's `v`) runs as a [`ChildGroup`]: in a process group of its own, so that the helpers it
//! starts in turn (the `rerun` tool is a Python script that starts the viewer's binary) are
//! reached too. The group is ended when the value is dropped, and when `dlo` ends by SIGINT,
//! SIGTERM or SIGHUP (an SSH connection that drops): a signal handler, installed with the first
//! group, sends SIGTERM to every live group and then lets the signal end `dlo` as it would
//! have. Where `dlo` itself is killed outright (SIGKILL), the direct child still gets SIGTERM
//! from the kernel (`PR_SET_PDEATHSIG`).

use std::io;
use std::os::unix::process::CommandExt;
use std::process::{Child, Command, ExitStatus};
use std::sync::Once;
use std::sync::atomic::{AtomicI32, Ordering};
use std::time::{Duration, Instant};

/// Process groups to end on a signal; 0 marks a free slot. A fixed array of atomics, so that the
/// signal handler reads it without locks or allocation.
static GROUPS: [AtomicI32; 16] = [const { AtomicI32::new(0) }; 16];

static HANDLERS: Once = Once::new();

/// The signals after which no child of `dlo` is left running.
pub const ENDING_SIGNALS: [libc::c_int; 3] = [libc::SIGINT, libc::SIGTERM, libc::SIGHUP];

extern "C" fn on_ending_signal(sig: libc::c_int) {
    for g in &GROUPS {
        let pgid = g.load(Ordering::SeqCst);
        if pgid > 0 {
            // SAFETY: kill(2) is async-signal-safe; a negative pid names the process group.
            unsafe { libc::kill(-pgid, libc::SIGTERM) };
        }
    }
    // SAFETY: signal(2) and raise(3) are async-signal-safe; with the default action restored,
    // the signal ends the process as it would have without this handler.
    unsafe {
        libc::signal(sig, libc::SIG_DFL);
        libc::raise(sig);
    }
}

fn install_handlers() {
    HANDLERS.call_once(|| {
        for sig in ENDING_SIGNALS {
            // SAFETY: a zeroed sigaction is a valid value to fill in; the handler only calls
            // async-signal-safe functions and reads atomics.
            unsafe {
                let mut sa: libc::sigaction = std::mem::zeroed();
                sa.sa_sigaction = on_ending_signal as *const () as libc::sighandler_t;
                libc::sigemptyset(&mut sa.sa_mask);
                sa.sa_flags = libc::SA_RESTART;
                libc::sigaction(sig, &sa, std::ptr::null_mut());
            }
        }
    });
}

/// A started program and its process group, ended with `dlo` (see the module's doc).
#[derive(Debug)]
pub struct ChildGroup {
    child: Child,
    slot: Option<usize>,
    done: bool,
}

impl ChildGroup {
    /// Starts `cmd` as the leader of a new process group, registered for ending on a signal.
    pub fn spawn(cmd: &mut Command) -> io::Result<ChildGroup> {
        install_handlers();
        cmd.process_group(0);
        let parent = std::process::id();
        // SAFETY: the closure runs in the child between fork and exec and only calls prctl(2)
        // and getppid(2), both async-signal-safe.
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(io::Error::last_os_error());
                }
                // The parent may have ended before prctl took effect.
                if libc::getppid() as u32 != parent {
                    return Err(io::Error::other("the parent ended while starting"));
                }
                Ok(())
            });
        }
        let child = cmd.spawn()?;
        let pgid = child.id() as i32;
        let slot = GROUPS.iter().position(|g| {
            g.compare_exchange(0, pgid, Ordering::SeqCst, Ordering::SeqCst)
                .is_ok()
        });
        Ok(ChildGroup {
            child,
            slot,
            done: false,
        })
    }

    /// The child's process id (also its process group's).
    pub fn id(&self) -> u32 {
        self.child.id()
    }

    /// Waits for the child to end; its group is then ended too (helpers it left behind).
    pub fn wait(&mut self) -> io::Result<ExitStatus> {
        let status = self.child.wait()?;
        self.end_group();
        Ok(status)
    }

    /// The child's status if it has ended.
    pub fn try_wait(&mut self) -> io::Result<Option<ExitStatus>> {
        self.child.try_wait()
    }

    /// Ends the whole group: SIGTERM, then SIGKILL to what is left after two seconds.
    pub fn kill(&mut self) {
        self.end_group();
        let _ = self.child.wait();
    }

    fn end_group(&mut self) {
        if self.done {
            return;
        }
        self.done = true;
        let pgid = self.child.id() as i32;
        // SAFETY: kill(2) on our own child's process group.
        unsafe { libc::kill(-pgid, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(2);
        while group_alive(pgid) && Instant::now() < deadline {
            let _ = self.child.try_wait();
            std::thread::sleep(Duration::from_millis(20));
        }
        if group_alive(pgid) {
            // SAFETY: as above.
            unsafe { libc::kill(-pgid, libc::SIGKILL) };
        }
        if let Some(s) = self.slot.take() {
            GROUPS[s].store(0, Ordering::SeqCst);
        }
    }
}

impl Drop for ChildGroup {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Whether process group `pgid` has a member that is not a zombie.
fn group_alive(pgid: i32) -> bool {
    let Ok(dir) = std::fs::read_dir("/proc") else {
        // SAFETY: signal 0 only checks that the group exists.
        return unsafe { libc::kill(-pgid, 0) } == 0;
    };
    dir.flatten().any(|e| {
        let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) else {
            return false;
        };
        // After the command name's closing parenthesis: state, ppid, pgrp.
        let Some(rest) = stat.rsplit_once(") ").map(|(_, r)| r) else {
            return false;
        };
        let mut f = rest.split(' ');
        let state = f.next();
        let _ppid = f.next();
        let pgrp = f.next().and_then(|p| p.parse::<i32>().ok());
        pgrp == Some(pgid) && !matches!(state, Some("Z" | "X"))
    })
}
