//! Fuzz bag reading as `wmwatch dataset import-rosbag` does it: any bytes as a `.mcap` file,
//! opened, its summary read for the topics, then every message streamed. Nothing may panic or
//! abort (an allocation the input's lengths ask for included); a file cut short reports a cut
//! inside the file; the reader never claims to have read past the file's end.
//!
//!     cargo test -p wmwatch-ros --test damaged_bags -- --ignored write_fuzz_seeds   # seeds corpus/read_bag
//!     cd crates/data/ros/fuzz && cargo +nightly fuzz run read_bag -- -max_total_time=600
#![no_main]

use libfuzzer_sys::fuzz_target;
use wmwatch_ros::bag::Bag;

fuzz_target!(|data: &[u8]| {
    // The importer reads files: one per fuzzing process, rewritten for every input.
    let path = std::env::temp_dir().join(format!("wmwatch-ros-fuzz-{}.mcap", std::process::id()));
    std::fs::write(&path, data).expect("the temporary folder is writable");
    let bag = Bag::open(&path).expect("an existing file opens");
    let _ = bag.topics();
    let mut messages = bag.messages();
    for m in messages.by_ref() {
        if m.is_err() {
            break;
        }
    }
    let len = data.len() as u64;
    assert!(messages.bytes_read() <= len, "read {} of {len} bytes", messages.bytes_read());
    for c in messages.cut_short() {
        assert!(c.at <= len && c.file_len == len, "{c:?}");
    }
});
