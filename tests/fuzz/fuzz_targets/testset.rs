//! EPH test-set JSON reader: any bytes give a test set or an error naming the file; every
//! instance of a test set is either valid (and its per-goal fields build) or a clear error.
#![no_main]

use std::path::Path;

use eph::instance::TestSet;
use eph::planner::Problem;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("t.json");
    let set = match TestSet::parse(path, data) {
        Ok(s) => s,
        Err(e) => {
            let m = e.to_string();
            assert!(m.starts_with("t.json"), "{m}");
            assert!(m.contains("\n  fix: "), "{m}");
            return;
        }
    };
    assert!(!set.is_empty());
    for k in 0..set.len().min(8) {
        match set.instance(k) {
            Ok(inst) => {
                assert_eq!(inst.max_steps, Some(set.max_steps));
                let reach = inst.check_reachable();
                let problem = Problem::new(inst);
                assert_eq!(reach.is_ok(), problem.is_ok());
            }
            Err(e) => {
                let m = e.to_string();
                assert!(m.contains(&format!("instances[{k}]")), "{m}");
            }
        }
    }
    assert!(set.instance(set.len()).is_err());
});
