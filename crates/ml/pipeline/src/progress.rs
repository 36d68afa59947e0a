//! How a long operation tells its caller how far it is: the CLI draws a bar, a test hears
//! nothing ([`Silent`]).

/// Hears a long operation advance. One stage at a time: [`start`](Self::start), then
/// [`inc`](Self::inc) per item, then [`finish`](Self::finish). `Sync`: scoring workers report
/// from their own threads.
pub trait Progress: Sync {
    /// A stage of `len` items begins: `what` names it (`scoring`, a method's name, `frames`),
    /// `unit` its items (`episode`, `epoch`).
    fn start(&self, what: &str, unit: &str, len: u64);
    /// One more item is done.
    fn inc(&self);
    /// A status beside the count (a loss, a rate).
    fn message(&self, text: String);
    /// The stage is over.
    fn finish(&self);
}

/// A [`Progress`] that ignores everything.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Progress for Silent {
    fn start(&self, _what: &str, _unit: &str, _len: u64) {}
    fn inc(&self) {}
    fn message(&self, _text: String) {}
    fn finish(&self) {}
}
