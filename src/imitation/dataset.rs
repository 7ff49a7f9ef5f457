//! The on-disk training set: flat little-endian arrays that `models/train.py` memory-maps.
//!
//! One *sample* is one agent at one step; one *team* is all agents of one episode at one step
//! (communication happens within a team). Files in the output folder (S samples, T teams,
//! E edges, H hidden size):
//!
//! | file | type | shape | meaning |
//! |---|---|---|---|
//! | `obs.u8` | u8 | S × 6 × 9 × 9 | the observation (0/1), exactly what the solver feeds the network |
//! | `last_act.u8` | u8 | S | `last_act` input as an action index, 5 = the all-zero first step |
//! | `hidden.f32` | f32 | S × H | hidden-state input from the rollout's network |
//! | `pos.i32` | i32 | S × 2 | (row, col) |
//! | `label.u8` | u8 | S | expert action, 255 = no label (the search gave up) |
//! | `ctg.f32` | f32 | S | steps until on goal for good in the expert plan, −1 = no label |
//! | `dist.f32` | f32 | S | shortest-path distance to the goal |
//! | `q.f32` | f32 | S × 5 | the rollout network's Q (lets the trainer check its forward pass) |
//! | `teams.i64` | i64 | T × 4 | first sample, agents, first edge, edges |
//! | `edges.u32` | u32 | E × 2 | communication mask entries (i, j) "i needs j", team-local |
//!
//! plus `meta.json` (counts, sizes, options) and `episodes.jsonl` (one line per episode).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Everything one episode contributes, kept in memory until it is written in episode order.
#[derive(Default)]
pub struct EpisodeData {
    pub obs: Vec<u8>,
    pub last_act: Vec<u8>,
    pub hidden: Vec<f32>,
    pub pos: Vec<i32>,
    pub label: Vec<u8>,
    pub ctg: Vec<f32>,
    pub dist: Vec<f32>,
    pub q: Vec<f32>,
    /// Per team: (agents, edges); offsets are added when written.
    pub teams: Vec<(u32, u32)>,
    pub edges: Vec<u32>,
}

impl EpisodeData {
    pub fn samples(&self) -> usize {
        self.last_act.len()
    }
}

struct Out {
    path: PathBuf,
    w: BufWriter<File>,
}

impl Out {
    fn create(dir: &Path, name: &str) -> Result<Out> {
        let path = dir.join(name);
        let f = File::create(&path).map_err(|e| Error::write(&path, e))?;
        Ok(Out {
            path,
            w: BufWriter::with_capacity(1 << 20, f),
        })
    }

    fn bytes(&mut self, b: &[u8]) -> Result<()> {
        self.w.write_all(b).map_err(|e| Error::write(&self.path, e))
    }

    fn f32s(&mut self, v: &[f32]) -> Result<()> {
        let b: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.bytes(&b)
    }

    fn finish(mut self) -> Result<()> {
        self.w.flush().map_err(|e| Error::write(&self.path, e))
    }
}

/// Appends episodes to the files of one folder.
pub struct Writer {
    dir: PathBuf,
    files: Vec<Out>,
    pub samples: u64,
    pub teams: u64,
    pub edges: u64,
    pub labelled: u64,
}

const FILES: [&str; 10] = [
    "obs.u8",
    "last_act.u8",
    "hidden.f32",
    "pos.i32",
    "label.u8",
    "ctg.f32",
    "dist.f32",
    "q.f32",
    "teams.i64",
    "edges.u32",
];

impl Writer {
    pub fn create(dir: &Path) -> Result<Writer> {
        std::fs::create_dir_all(dir).map_err(|e| Error::write(dir, e))?;
        let files = FILES
            .iter()
            .map(|n| Out::create(dir, n))
            .collect::<Result<Vec<_>>>()?;
        Ok(Writer {
            dir: dir.to_path_buf(),
            files,
            samples: 0,
            teams: 0,
            edges: 0,
            labelled: 0,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn append(&mut self, e: &EpisodeData) -> Result<()> {
        let f = &mut self.files;
        f[0].bytes(&e.obs)?;
        f[1].bytes(&e.last_act)?;
        f[2].f32s(&e.hidden)?;
        let pos: Vec<u8> = e.pos.iter().flat_map(|x| x.to_le_bytes()).collect();
        f[3].bytes(&pos)?;
        f[4].bytes(&e.label)?;
        f[5].f32s(&e.ctg)?;
        f[6].f32s(&e.dist)?;
        f[7].f32s(&e.q)?;
        let mut teams = Vec::with_capacity(e.teams.len() * 32);
        let (mut s, mut k) = (self.samples as i64, self.edges as i64);
        for &(n, m) in &e.teams {
            for v in [s, n as i64, k, m as i64] {
                teams.extend_from_slice(&v.to_le_bytes());
            }
            s += n as i64;
            k += m as i64;
        }
        f[8].bytes(&teams)?;
        let edges: Vec<u8> = e.edges.iter().flat_map(|x| x.to_le_bytes()).collect();
        f[9].bytes(&edges)?;
        self.samples += e.samples() as u64;
        self.teams += e.teams.len() as u64;
        self.edges += e.edges.len() as u64 / 2;
        self.labelled += e.label.iter().filter(|&&l| l != 255).count() as u64;
        Ok(())
    }

    pub fn finish(self) -> Result<()> {
        for f in self.files {
            f.finish()?;
        }
        Ok(())
    }
}
