//! Loopback ports for tests: bound at port 0 so the kernel picks a free one, and read back.

use std::net::TcpListener;

/// A listener on a free loopback port, and its port. Held, so nothing else can take the port:
/// the race-free choice where the test itself accepts on it.
pub fn loopback_listener() -> (TcpListener, u16) {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind 127.0.0.1:0");
    let port = listener.local_addr().expect("a bound listener's address").port();
    (listener, port)
}

/// A loopback port that was free a moment ago: bound at 0, read back and released, for a
/// child process or a Zenoh endpoint to bind (another process could take it in between; the
/// kernel hands out ephemeral ports in turn, which makes that rare).
pub fn free_port() -> u16 {
    loopback_listener().1
}

/// The first of `n` consecutive loopback ports that were free a moment ago (`wmwatch run`
/// puts its stages' metrics on consecutive ports).
pub fn free_ports(n: u16) -> u16 {
    loop {
        let port = free_port();
        if port < u16::MAX - n && (1..n).all(|i| TcpListener::bind(("127.0.0.1", port + i)).is_ok()) {
            return port;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_held_listener_keeps_its_port() {
        let (listener, port) = loopback_listener();
        assert_ne!(port, 0);
        assert_eq!(listener.local_addr().unwrap().port(), port);
        assert!(TcpListener::bind(("127.0.0.1", port)).is_err(), "port {port} bound twice");
    }

    #[test]
    fn a_free_port_can_be_bound_again() {
        let port = free_port();
        assert_ne!(port, 0);
        TcpListener::bind(("127.0.0.1", port)).unwrap();
    }

    #[test]
    fn consecutive_ports_are_all_free() {
        let first = free_ports(4);
        let held: Vec<TcpListener> = (0..4).map(|i| TcpListener::bind(("127.0.0.1", first + i)).unwrap()).collect();
        assert_eq!(held.len(), 4);
    }
}
