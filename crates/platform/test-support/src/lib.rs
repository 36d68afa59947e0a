//! What the tests of every crate share: loopback ports bound at 0 and read back ([`ports`]), a
//! service's readiness from its liveliness token ([`ready`]), bounded polling ([`wait_for`]),
//! and child processes that end with the test ([`ChildGuard`]). A dev-dependency only; it
//! depends on no wmwatch crate but the wire contract, so any crate's tests can use it.

pub mod ports;
pub mod ready;

use std::time::{Duration, Instant};

pub use ports::{free_port, free_ports, loopback_listener};
pub use ready::{ReadyWatch, ready_service};

/// Polls `f` until it returns `Some`, or panics after `timeout` naming `what`.
pub fn wait_for<T>(what: &str, timeout: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(Instant::now() < deadline, "timed out after {timeout:?} waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Kills a child process on drop, so a failing test leaves nothing running.
#[derive(Debug)]
pub struct ChildGuard(pub std::process::Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wait_for_returns_what_the_poll_found() {
        let mut n = 0;
        assert_eq!(
            wait_for("the third poll", Duration::from_secs(5), || {
                n += 1;
                (n == 3).then_some(n)
            }),
            3
        );
    }

    #[test]
    #[should_panic(expected = "waiting for nothing")]
    fn wait_for_gives_up_after_its_timeout() {
        wait_for::<()>("nothing", Duration::from_millis(50), || None);
    }

    #[test]
    fn a_guarded_child_is_killed_on_drop() {
        let child = std::process::Command::new("sleep").arg("60").spawn().unwrap();
        let pid = child.id();
        drop(ChildGuard(child));
        // Reaped by the guard: no process of that id is our child any more.
        let status = std::process::Command::new("kill")
            .args(["-0", &pid.to_string()])
            .stderr(std::process::Stdio::null())
            .status()
            .unwrap();
        assert!(!status.success(), "sleep {pid} still runs");
    }
}
