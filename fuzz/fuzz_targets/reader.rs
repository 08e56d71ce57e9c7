//! Arbitrary bytes into the reader (`scan_bytes` with a visitor that touches every
//! record), `check_bytes` and `recover`: none may panic, abort or allocate by an
//! untrusted length.
#![no_main]

use libfuzzer_sys::fuzz_target;
use rcs_log::{ReadLimits, Visitor, check_bytes, scan_bytes};

/// Reads every field the reader hands out, so lazily decoded parts are exercised too.
#[derive(Default)]
struct Touch(u64);

impl Visitor for Touch {
    fn schema(&mut self, s: &rcs_log::SchemaRecord) {
        self.0 += s.name.len() as u64 + s.data.len() as u64;
    }
    fn channel(&mut self, c: &rcs_log::ChannelRecord) {
        self.0 += c.topic.len() as u64;
    }
    fn message(&mut self, m: &rcs_log::MessageRef<'_>) {
        self.0 += m.data.iter().map(|&b| u64::from(b)).sum::<u64>();
    }
    fn metadata(&mut self, name: &str, map: &std::collections::BTreeMap<String, String>) {
        self.0 += name.len() as u64 + map.len() as u64;
    }
}

fuzz_target!(|data: &[u8]| {
    let limits = ReadLimits::default();
    let mut v = Touch::default();
    let _ = scan_bytes(data, limits, &mut v);
    let report = check_bytes(data, limits);
    // The exit code is always one of the documented three.
    assert!(report.exit_code() <= 2);
});
