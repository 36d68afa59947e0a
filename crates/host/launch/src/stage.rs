//! A stage under supervision: this executable's service subcommand in its own process, restarted
//! after a back-off when it exits ([`wmwatch_runtime::supervise`]: 0.25 s doubling up to 8 s; not
//! after the bad-usage code 2, which would fail again), with the parent-death signal SIGTERM so
//! that it stops when its parent dies, even by SIGKILL; its CPU meter and its metrics port.

use std::time::Duration;

use wmwatch_runtime::procstat::CpuMeter;
use wmwatch_runtime::supervise::{RestartPolicy, Supervised, Supervision};

/// One stage under supervision.
pub struct Stage {
    /// The stage's subcommand (`ingest`, `tokenizer`, `scorer`, `alerter`).
    pub name: &'static str,
    /// The supervised process.
    pub process: Supervised,
    /// Its CPU use since the last sample (re-made at each restart).
    pub cpu: CpuMeter,
    /// Where its /metrics are, on 127.0.0.1.
    pub metrics_port: u16,
}

impl std::fmt::Debug for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stage")
            .field("name", &self.name)
            .field("pid", &self.process.pid())
            .field("metrics_port", &self.metrics_port)
            .finish_non_exhaustive()
    }
}

/// What [`Stage::supervise`] saw.
#[derive(Debug)]
pub enum StageEvent {
    /// The stage exited; it is started again after `wait`.
    Exited {
        /// How it exited.
        status: String,
        /// The back-off before its restart.
        wait: Duration,
    },
    /// The stage was started again.
    Restarted {
        /// Its restarts so far.
        restarts: u32,
        /// Its new pid.
        pid: u32,
    },
}

impl Stage {
    /// Starts a stage: this executable with `args`.
    pub fn start(name: &'static str, args: &[String], metrics_port: u16) -> anyhow::Result<Self> {
        let process = Supervised::start(name, &std::env::current_exe()?, args, RestartPolicy::default())?;
        let cpu = CpuMeter::new(process.pid().unwrap_or(0));
        Ok(Self { name, process, cpu, metrics_port })
    }

    /// Polls the process: reports an exit and its restart (a new CPU meter for the new pid).
    pub fn supervise(&mut self) -> anyhow::Result<Option<StageEvent>> {
        Ok(match self.process.poll()? {
            Supervision::Exited { status, wait } => Some(StageEvent::Exited { status: status.to_string(), wait }),
            Supervision::Restarted => {
                let pid = self.process.pid().unwrap_or(0);
                self.cpu = CpuMeter::new(pid);
                Some(StageEvent::Restarted { restarts: self.process.restarts(), pid })
            }
            _ => None,
        })
    }
}

/// Starts a stage (this executable with `args`) unsupervised, its stdout and stderr into `log`
/// when given, with the parent-death signal.
pub fn start_logged(args: &[String], log: Option<&std::path::Path>) -> anyhow::Result<tokio::process::Child> {
    Ok(wmwatch_runtime::supervise::start(&std::env::current_exe()?, args, log)?)
}

/// Stops processes: SIGTERM to each, then waits up to 10 s for each before killing it.
pub async fn stop(children: &mut [&mut tokio::process::Child]) {
    for c in children.iter() {
        if let Some(pid) = c.id().and_then(|p| rustix::process::Pid::from_raw(p as i32)) {
            rustix::process::kill_process(pid, rustix::process::Signal::TERM).ok();
        }
    }
    for c in children.iter_mut() {
        if tokio::time::timeout(Duration::from_secs(10), c.wait()).await.is_err() {
            c.kill().await.ok();
        }
    }
}

/// The Prometheus text of the stage whose metrics listen on 127.0.0.1:`port` (None when it does
/// not answer within 5 s).
pub async fn scrape(port: u16) -> Option<String> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let fut = async {
        let mut s = tokio::net::TcpStream::connect(("127.0.0.1", port)).await.ok()?;
        s.write_all(b"GET /metrics HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").await.ok()?;
        let mut out = String::new();
        s.read_to_string(&mut out).await.ok()?;
        Some(out)
    };
    tokio::time::timeout(Duration::from_secs(5), fut).await.ok().flatten()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A scrape of a port with nothing behind it is None, and of a listener its whole answer.
    #[tokio::test]
    async fn scrape_reads_the_whole_answer() {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let port = listener.local_addr().unwrap().port();
        let server = tokio::spawn(async move {
            let (mut s, _) = listener.accept().await.unwrap();
            let mut buf = [0u8; 256];
            let n = s.read(&mut buf).await.unwrap();
            assert!(std::str::from_utf8(&buf[..n]).unwrap().starts_with("GET /metrics"));
            s.write_all(b"HTTP/1.1 200 OK\r\n\r\nwmwatch_x_total 3\n").await.unwrap();
        });
        let text = scrape(port).await.unwrap();
        assert!(text.ends_with("wmwatch_x_total 3\n"), "{text}");
        server.await.unwrap();
        drop(tokio::net::TcpListener::bind(("127.0.0.1", port)).await.unwrap());
        assert!(scrape(port).await.is_none());
    }

    /// `stop` ends a process that ignores nothing: SIGTERM is enough, and it is waited for.
    #[tokio::test]
    async fn stop_terminates_and_reaps() {
        let mut child = tokio::process::Command::new("sleep").arg("30").spawn().unwrap();
        stop(&mut [&mut child]).await;
        let status = child.try_wait().unwrap().expect("reaped");
        assert!(!status.success());
    }
}
