//! Benchmarks for wmwatch. Criterion benches live in `benches/`; cross-process latency runs as
//! standalone binaries in `src/bin/` (see each file's header for what it measures and how).
