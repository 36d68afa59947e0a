//! Supervision of a host's stages: each stage a child process, started again after it exits,
//! with a back-off, and stopped when its supervisor dies.
//!
//! The restart policy is data ([`RestartPolicy`]): the first restart waits `first`, each next
//! one twice as long, up to `max`. A stage that exits with the bad-usage code
//! ([`crate::service::Exit::Usage`], its configuration) is not restarted: it would fail again.
//! Every child gets the parent-death signal (SIGTERM), so the stages go with the supervisor
//! even when it is SIGKILLed.

use std::process::{ExitStatus, Stdio};
use std::time::Duration;

use tokio::time::Instant;

/// When a stage that exited is started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RestartPolicy {
    /// The wait before the first restart.
    pub first: Duration,
    /// The longest wait.
    pub max: Duration,
}

impl Default for RestartPolicy {
    /// 0.25 s, doubling, up to 8 s.
    fn default() -> Self {
        Self { first: Duration::from_millis(250), max: Duration::from_secs(8) }
    }
}

impl RestartPolicy {
    /// The wait before restart number `restarts + 1`.
    pub fn delay(&self, restarts: u32) -> Duration {
        self.first.saturating_mul(1 << restarts.min(16)).min(self.max)
    }
}

/// Starts a child process running `program args`, its stdout and stderr into `log` when
/// given, that receives SIGTERM when this process dies.
pub fn start(
    program: &std::path::Path,
    args: &[String],
    log: Option<&std::path::Path>,
) -> std::io::Result<tokio::process::Child> {
    let mut cmd = tokio::process::Command::new(program);
    cmd.args(args).stdin(Stdio::null()).kill_on_drop(true);
    if let Some(path) = log {
        let file = std::fs::File::create(path)?;
        cmd.stdout(file.try_clone()?).stderr(file);
    }
    // SAFETY: the closure runs in the child between fork and exec and calls only prctl(2),
    // which is async-signal-safe; it allocates nothing and touches no lock.
    unsafe {
        cmd.pre_exec(|| {
            rustix::process::set_parent_process_death_signal(Some(rustix::process::Signal::TERM))
                .map_err(std::io::Error::from)
        });
    }
    cmd.spawn()
}

/// What [`Supervised::poll`] saw.
#[derive(Debug, PartialEq, Eq)]
pub enum Supervision {
    /// Nothing changed.
    Running,
    /// The stage exited; it starts again after `wait`.
    Exited {
        /// How it exited.
        status: ExitStatus,
        /// The back-off before the restart.
        wait: Duration,
    },
    /// The stage was started again (its restart count is in [`Supervised::restarts`]).
    Restarted,
}

/// Why supervision stops.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SuperviseError {
    /// The stage exited with the bad-usage code: its configuration is wrong.
    #[error("the {name} process exited with a configuration error ({status}); not restarting it")]
    Usage {
        /// The stage.
        name: String,
        /// How it exited.
        status: ExitStatus,
    },
    /// It could not be started again.
    #[error("cannot start the {name} process again")]
    Start {
        /// The stage.
        name: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
}

/// One supervised stage.
#[derive(Debug)]
pub struct Supervised {
    /// Its name, for messages.
    pub name: String,
    program: std::path::PathBuf,
    args: Vec<String>,
    policy: RestartPolicy,
    process: tokio::process::Child,
    restarts: u32,
    restart_at: Option<Instant>,
}

impl Supervised {
    /// Starts `program args` under `policy`.
    pub fn start(
        name: &str,
        program: &std::path::Path,
        args: &[String],
        policy: RestartPolicy,
    ) -> std::io::Result<Self> {
        let process = start(program, args, None)?;
        Ok(Self {
            name: name.into(),
            program: program.into(),
            args: args.to_vec(),
            policy,
            process,
            restarts: 0,
            restart_at: None,
        })
    }

    /// The running process (after an exit, the exited one until its restart).
    pub fn process(&mut self) -> &mut tokio::process::Child {
        &mut self.process
    }

    /// Its pid, while it has one.
    pub fn pid(&self) -> Option<u32> {
        self.process.id()
    }

    /// Times it was started again.
    pub fn restarts(&self) -> u32 {
        self.restarts
    }

    /// Notices an exit and schedules the restart; starts it when due. Call it often (every
    /// 100 ms or so: an exit is noticed at the next call).
    pub fn poll(&mut self) -> Result<Supervision, SuperviseError> {
        if let Some(at) = self.restart_at {
            if Instant::now() < at {
                return Ok(Supervision::Running);
            }
            self.process = start(&self.program, &self.args, None)
                .map_err(|source| SuperviseError::Start { name: self.name.clone(), source })?;
            self.restarts += 1;
            self.restart_at = None;
            return Ok(Supervision::Restarted);
        }
        match self.process.try_wait() {
            Ok(Some(status)) => {
                if status.code() == Some(crate::service::Exit::Usage as i32) {
                    return Err(SuperviseError::Usage { name: self.name.clone(), status });
                }
                let wait = self.policy.delay(self.restarts);
                self.restart_at = Some(Instant::now() + wait);
                Ok(Supervision::Exited { status, wait })
            }
            _ => Ok(Supervision::Running),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_back_off_doubles_up_to_the_longest_wait() {
        let p = RestartPolicy::default();
        let waits: Vec<u64> = (0..8).map(|k| p.delay(k).as_millis() as u64).collect();
        assert_eq!(waits, [250, 500, 1000, 2000, 4000, 8000, 8000, 8000]);
        assert_eq!(p.delay(u32::MAX), Duration::from_secs(8));
    }

    async fn until(s: &mut Supervised, want: impl Fn(&Supervision) -> bool) -> Supervision {
        tokio::time::timeout(Duration::from_secs(20), async {
            loop {
                let e = s.poll().expect("supervised");
                if want(&e) {
                    return e;
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        })
        .await
        .expect("the stage changed in time")
    }

    #[tokio::test]
    async fn an_exited_stage_is_started_again_after_its_back_off() {
        let policy = RestartPolicy { first: Duration::from_millis(50), max: Duration::from_millis(100) };
        let sh = std::path::Path::new("/bin/sh");
        let mut s = Supervised::start("quick", sh, &["-c".into(), "exit 1".into()], policy).unwrap();
        let e = until(&mut s, |e| matches!(e, Supervision::Exited { .. })).await;
        assert!(
            matches!(e, Supervision::Exited { wait, status } if wait == Duration::from_millis(50) && status.code() == Some(1))
        );
        until(&mut s, |e| *e == Supervision::Restarted).await;
        assert_eq!(s.restarts(), 1);
        // The second exit waits twice as long.
        let e = until(&mut s, |e| matches!(e, Supervision::Exited { .. })).await;
        assert!(matches!(e, Supervision::Exited { wait, .. } if wait == Duration::from_millis(100)));
    }

    #[tokio::test]
    async fn a_configuration_error_is_not_restarted() {
        let sh = std::path::Path::new("/bin/sh");
        let mut s = Supervised::start("bad", sh, &["-c".into(), "exit 2".into()], RestartPolicy::default()).unwrap();
        let e = tokio::time::timeout(Duration::from_secs(20), async {
            loop {
                match s.poll() {
                    Ok(_) => tokio::time::sleep(Duration::from_millis(10)).await,
                    Err(e) => return e,
                }
            }
        })
        .await
        .unwrap();
        assert!(matches!(e, SuperviseError::Usage { .. }), "{e}");
        assert!(e.to_string().contains("the bad process exited with a configuration error"), "{e}");
    }
}
