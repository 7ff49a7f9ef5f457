//! `.scen` reader and the scen + map instance loader, through real files (as the CLI reads them).
//!
//! Input: `MAP BYTES \0 SCEN BYTES` (no `\0`: the whole input is the scen, with a fixed small
//! map). Checks: no panics; errors name the file; a loaded instance satisfies `Instance::new`'s
//! rules and its reachability check and per-goal fields do not panic either.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use eph::instance::movingai::{load_scen_instance, parse_scen};
use eph::planner::Problem;
use libfuzzer_sys::fuzz_target;

const DEFAULT_MAP: &[u8] = b"type octile\nheight 3\nwidth 4\nmap\n....\n.@@.\n....\n";

fn dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = std::env::temp_dir().join(format!("eph-fuzz-scen-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    })
}

fuzz_target!(|data: &[u8]| {
    let (map, scen) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (DEFAULT_MAP, data),
    };
    let scen_path = dir().join("s.scen");
    match parse_scen(&scen_path, scen) {
        Ok(entries) => {
            for w in entries.windows(2) {
                assert!(w[0].line < w[1].line);
            }
            for e in &entries {
                assert!(e.line >= 2 && !e.map_file.is_empty());
                assert!(e.columns.windows(2).all(|c| c[0] < c[1]));
            }
        }
        Err(e) => {
            let m = e.to_string();
            assert!(m.starts_with(scen_path.to_str().unwrap()), "{m}");
            return;
        }
    }
    let map_path = dir().join("m.map");
    std::fs::write(&scen_path, scen).unwrap();
    std::fs::write(&map_path, map).unwrap();
    // The first agent line only, and all of them.
    for agents in [Some(1), None] {
        match load_scen_instance(&scen_path, agents, Some(&map_path)) {
            Ok(inst) => {
                let g = &inst.grid;
                for (&s, &t) in inst.starts.iter().zip(&inst.goals) {
                    assert!(g.is_free(s) && g.is_free(t));
                }
                let reach = inst.check_reachable();
                // The reader rejects unreachable goals itself (naming the scen line).
                assert!(reach.is_ok(), "{:?}", reach.as_ref().err());
                let problem = Problem::new(inst);
                assert_eq!(reach.is_ok(), problem.is_ok());
                if let (Ok(d), Ok(p)) = (reach, problem) {
                    assert_eq!(d, p.distances());
                }
            }
            Err(e) => {
                let m = e.to_string();
                assert!(m.contains("fix: "), "{m}");
            }
        }
    }
});
