//! The native evaluator: one network step for a batch of episodes (ensemble members), with the
//! activation caches described in the module docs of `network::native`.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hash, Hasher};
use std::sync::Arc;
use std::time::Instant;

use rayon::prelude::*;

use super::gemm::{gemm, gemm_par, Packed};
use super::math;
use super::{CommLayer, NativeNet, ACTIONS};
use crate::error::Result;
use crate::grid::{Action, Grid, Pos};
use crate::network::{argmax, NetOutput, Policy, QValues, StepInput};
use crate::observe::{GoalFields, Occupancy, FOV, FOV_RADIUS};

/// Steps between cache generations: an entry unused for this many steps may be dropped.
const GENERATION_STEPS: u64 = 8;
/// Default memory for the activation caches of one evaluator. A generation that outgrows half of
/// it starts the next one early: with hundreds of agents in a crowded map (den312d at 256 agents,
/// ~1000 passes per member-step) eight steps of patches took 9 GB per model and the shipped
/// four-model list was killed for memory. Results are a pure function of their keys, so this
/// changes only how much is recomputed, never a number.
pub const CACHE_BYTES: usize = 1 << 30;
/// Cap on the caches of all the models of one solve together: a longer list shares it out, each
/// model an equal part. Why: at 256 agents the eight-file list, with its 8 GiB, peaks at 17.3 GB
/// on a 23 GB machine, and twelve files at [`CACHE_BYTES`] each could add 4 GiB more. Eight files
/// or fewer keep their full budget, so they run as before.
pub const LIST_CACHE_BYTES: usize = 8 * CACHE_BYTES;
const SELF: u8 = 255;
/// Patches per matrix product: the gathered rows stay in the core's cache.
const CHUNK: usize = 96;

#[derive(Default)]
struct Fx(u64);

impl Hasher for Fx {
    #[inline]
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(b as u64);
        }
    }
    #[inline]
    fn write_u8(&mut self, i: u8) {
        self.write_u64(i as u64)
    }
    #[inline]
    fn write_u32(&mut self, i: u32) {
        self.write_u64(i as u64)
    }
    #[inline]
    fn write_u64(&mut self, i: u64) {
        self.0 = (self.0.rotate_left(5) ^ i).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
    #[inline]
    fn write_u128(&mut self, i: u128) {
        self.write_u64(i as u64);
        self.write_u64((i >> 64) as u64);
    }
    #[inline]
    fn write_usize(&mut self, i: usize) {
        self.write_u64(i as u64)
    }
    #[inline]
    fn finish(&self) -> u64 {
        // murmur3's finaliser: every input bit reaches the low (bucket) and high (tag) bits.
        let mut h = self.0;
        h ^= h >> 33;
        h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
        h ^= h >> 33;
        h = h.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
        h ^ (h >> 33)
    }
}

type FxMap<K, V> = HashMap<K, V, BuildHasherDefault<Fx>>;

/// (agent, top-left corner of the patch on the map, agents bits in the patch).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
struct Key {
    /// `agent << 32 | loc`.
    at: u64,
    mask_lo: u64,
    mask_hi: u32,
}

impl Key {
    #[inline]
    fn new(agent: u32, loc: u32, mask: u128) -> Key {
        Key {
            at: (agent as u64) << 32 | loc as u64,
            mask_lo: mask as u64,
            mask_hi: (mask >> 64) as u32,
        }
    }
}

#[inline]
fn loc(r: i32, c: i32) -> u32 {
    (((r + 64) as u32) << 16) | (c + 64) as u32
}

/// One cached level: two generations, each a map key → row of an arena.
struct Level {
    width: usize,
    cur: FxMap<Key, u32>,
    cur_data: Vec<f32>,
    old: FxMap<Key, u32>,
    old_data: Vec<f32>,
    lookups: u64,
    misses: u64,
}

impl Level {
    fn new(width: usize) -> Level {
        Level {
            width,
            cur: FxMap::default(),
            cur_data: Vec::new(),
            old: FxMap::default(),
            old_data: Vec::new(),
            lookups: 0,
            misses: 0,
        }
    }

    /// The row of `key` and whether it still has to be computed.
    #[inline]
    fn get(&mut self, key: Key) -> (u32, bool) {
        self.lookups += 1;
        let w = self.width;
        let next = (self.cur_data.len() / w) as u32;
        match self.cur.entry(key) {
            std::collections::hash_map::Entry::Occupied(e) => (*e.get(), false),
            std::collections::hash_map::Entry::Vacant(e) => {
                e.insert(next);
                if let Some(&o) = self.old.get(&key) {
                    let o = o as usize * w;
                    self.cur_data.extend_from_slice(&self.old_data[o..o + w]);
                    (next, false)
                } else {
                    self.misses += 1;
                    self.cur_data.resize(self.cur_data.len() + w, 0.0);
                    (next, true)
                }
            }
        }
    }

    fn row(&self, i: u32) -> &[f32] {
        &self.cur_data[i as usize * self.width..(i as usize + 1) * self.width]
    }

    /// Bytes held by the current generation (rows and map entries).
    fn cur_bytes(&self) -> usize {
        self.cur_data.len() * std::mem::size_of::<f32>()
            + self.cur.len() * (std::mem::size_of::<Key>() + std::mem::size_of::<u32>())
    }

    fn rotate(&mut self) {
        std::mem::swap(&mut self.cur, &mut self.old);
        std::mem::swap(&mut self.cur_data, &mut self.old_data);
        self.cur.clear();
        self.cur_data.clear();
    }

    fn clear(&mut self) {
        self.cur.clear();
        self.cur_data.clear();
        self.old.clear();
        self.old_data.clear();
    }
}

/// Counters of one evaluator (cumulative until [`Evaluator::clear`]).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct NetStats {
    /// Network steps (one per member and step).
    pub member_steps: u64,
    /// Agents over all member steps.
    pub agents: u64,
    /// Distinct (agent, position, view, last action, hidden state) evaluated.
    pub agent_evaluations: u64,
    /// Leave-one-out passes including self passes, of the evaluated agents.
    pub passes: u64,
    /// Passes over all agents before sharing (the ONNX graph's K summed).
    pub passes_unshared: u64,
    /// Encoder lookups / computed, per layer (1–3 patches, 4 = whole view).
    pub lookups: [u64; 4],
    pub computed: [u64; 4],
    /// Member steps that ran the communication block.
    pub comm_steps: u64,
    /// Seconds in `step`, and its parts: views and sharing, cache lookups, encoder products,
    /// GRU and head, communication and outputs.
    pub seconds: f64,
    pub seconds_views: f64,
    pub seconds_lookups: f64,
    pub seconds_encoder: f64,
    /// The encoder's parts: layers 1–2 (layer 1 on the fly), layer 3, layer 4 with `W_ih`.
    pub seconds_layers: [f64; 3],
    pub seconds_gru: f64,
    pub seconds_comm: f64,
}

impl NetStats {
    /// Adds another evaluator's counters (an ensemble over several models has one per model).
    pub fn add(&mut self, o: &NetStats) {
        macro_rules! sum {
            ($($field:ident),*; $($array:ident),*) => {
                $(self.$field += o.$field;)*
                $(for (mine, theirs) in self.$array.iter_mut().zip(o.$array) {
                    *mine += theirs;
                })*
            };
        }
        sum!(
            member_steps, agents, agent_evaluations, passes, passes_unshared, comm_steps, seconds,
            seconds_views, seconds_lookups, seconds_encoder, seconds_gru, seconds_comm;
            lookups, computed, seconds_layers
        );
    }
}

/// One episode's slot in a batched step: its inputs, hidden state and output.
pub struct Slot<'a> {
    pub pos: &'a [Pos],
    pub occupancy: &'a Occupancy,
    pub last_act: &'a [Option<Action>],
    /// `N × H`, updated in place.
    pub hidden: &'a mut Vec<f32>,
    pub out: &'a mut NetOutput,
    /// Which state-value head gives this episode's Q (0 unless the network serves several
    /// models, see [`NativeNet::share_trunk`]).
    pub head: usize,
}

/// A distinct agent evaluation.
struct Item {
    agent: u32,
    pos: Pos,
    mask: u128,
    last_act: Option<Action>,
    /// First pass (the self pass) in the pass arrays.
    first_pass: usize,
    passes: usize,
}

/// The native network with its caches; one per solve (the cache is keyed by agent index, so it
/// is valid for one instance's goals only: [`Evaluator::clear`] between instances).
pub struct Evaluator {
    net: Arc<NativeNet>,
    /// Caches and encoder work, split by agent (`agent % shards`) so that threads never share
    /// a map; results do not depend on the split.
    shards: Vec<Shard>,
    step_count: u64,
    /// See [`CACHE_BYTES`].
    cache_budget: usize,
    pub stats: NetStats,
    // per-step scratch
    items: Vec<Item>,
    item_hidden: Vec<f32>,
    item_of: Vec<u32>,
    item_map: FxMap<(u32, u32, u128, u8, u64), u32>,
    pass_cell: Vec<u8>,
    pass_f: Vec<u32>,
    gh: Vec<f32>,
    pass_h: Vec<f32>,
    pass_q: Vec<f32>,
    pass_act: Vec<u8>,
    views: Vec<(u128, u32, u32)>,
    seen: Vec<(u32, u8)>,
    zeros: Vec<f32>,
}

/// One agent shard's caches and pending encoder work.
struct Shard {
    levels: [Level; 4],
    todo: [Vec<(u32, [u32; 9])>; 4],
    /// Level-2 patches to compute: (row, agent, corner row, corner col, 5×5 agents bits).
    l1_todo: Vec<(u32, u32, i32, i32, u32)>,
    /// Items of this shard in this step, and the F rows of their passes in order.
    items: Vec<u32>,
    pass_f: Vec<u32>,
    a: Vec<f32>,
    c: Vec<f32>,
}

/// One item's self-pass rows (see `Shard::schedule`).
struct Memo {
    agent: u32,
    r0: i32,
    c0: i32,
    /// The self pass's view mask.
    mask: u128,
    l3: [u32; 9],
    l2: [u32; 25],
}

const NONE: u32 = u32::MAX;

/// Whether the `size`-square patch at view offset (r, c) contains the erased agent.
#[inline]
fn holds(erased: Option<(usize, usize)>, size: usize, r: usize, c: usize) -> bool {
    erased.is_some_and(|(jr, jc)| jr >= r && jr < r + size && jc >= c && jc < c + size)
}

/// The `t × t` window at (r, c) of a 9×9 view mask, row-major.
#[inline]
fn window(mask: u128, r: usize, c: usize, t: usize) -> u128 {
    let mut out = 0u128;
    for i in 0..t {
        let bits = (mask >> ((r + i) * FOV + c)) & ((1u128 << t) - 1);
        out |= bits << (i * t);
    }
    out
}

fn hidden_hash(h: &[f32]) -> u64 {
    let mut x = Fx::default();
    for v in h {
        x.write_u32(v.to_bits());
    }
    x.finish()
}

impl Evaluator {
    pub fn new(net: Arc<NativeNet>) -> Evaluator {
        let w = net.enc_width.clone();
        let g3 = 3 * net.hidden;
        let shards = (0..rayon::current_num_threads().max(1))
            .map(|_| Shard {
                levels: [
                    Level::new(w[0]),
                    Level::new(w[1]),
                    Level::new(w[2]),
                    Level::new(g3),
                ],
                todo: Default::default(),
                l1_todo: Vec::new(),
                items: Vec::new(),
                pass_f: Vec::new(),
                a: Vec::new(),
                c: Vec::new(),
            })
            .collect();
        Evaluator {
            shards,
            net,
            step_count: 0,
            cache_budget: CACHE_BYTES,
            stats: NetStats::default(),
            items: Vec::new(),
            item_hidden: Vec::new(),
            item_of: Vec::new(),
            item_map: FxMap::default(),
            pass_cell: Vec::new(),
            pass_f: Vec::new(),
            gh: Vec::new(),
            pass_h: Vec::new(),
            pass_q: Vec::new(),
            pass_act: Vec::new(),
            views: Vec::new(),
            seen: Vec::new(),
            zeros: vec![0.0; g3],
        }
    }

    /// Caps the activation caches at about `bytes` (default [`CACHE_BYTES`]; 0 keeps only the
    /// last step's). Outputs do not depend on it.
    pub fn with_cache_budget(mut self, bytes: usize) -> Evaluator {
        self.cache_budget = bytes;
        self
    }

    pub fn net(&self) -> &Arc<NativeNet> {
        &self.net
    }

    /// Forgets all cached activations and counters (call before another instance).
    pub fn clear(&mut self) {
        for l in self.shards.iter_mut().flat_map(|s| s.levels.iter_mut()) {
            l.clear();
        }
        self.step_count = 0;
        self.stats = NetStats::default();
    }

    /// One network step for every slot (each an episode of the same instance).
    pub fn step(&mut self, grid: &Grid, fields: &GoalFields, slots: &mut [Slot<'_>]) -> Result<()> {
        let started = Instant::now();
        if grid.height() > 60_000 || grid.width() > 60_000 {
            return Err(crate::error::Error::usage(
                format!(
                    "the native engine handles maps up to 60000 cells a side, not {}x{}",
                    grid.height(),
                    grid.width()
                ),
                "use --backend ort",
            ));
        }
        let net = self.net.clone();
        let hd = net.hidden;
        let g3 = 3 * hd;
        let heads = net.states;
        if let Some(slot) = slots.iter().find(|s| s.head >= heads) {
            return Err(crate::error::Error::usage(
                format!(
                    "an episode asks for state head {} of a network with {heads}",
                    slot.head
                ),
                "give each slot the head of its model in NativeNet::share_trunk's order",
            ));
        }
        self.items.clear();
        self.item_hidden.clear();
        self.item_of.clear();
        self.item_map.clear();
        self.pass_cell.clear();
        self.pass_f.clear();
        self.views.clear();

        // 1. Views and distinct agents.
        for slot in slots.iter_mut() {
            let n = slot.pos.len();
            if slot.hidden.len() != n * hd {
                slot.hidden.clear();
                slot.hidden.resize(n * hd, 0.0);
            }
            self.stats.member_steps += 1;
            self.stats.agents += n as u64;
            for (i, &p) in slot.pos.iter().enumerate() {
                let mut mask = 0u128;
                for wr in 0..FOV as i32 {
                    let r = p.row - FOV_RADIUS + wr;
                    if r < 0 || r as usize >= grid.height() {
                        continue;
                    }
                    for wc in 0..FOV as i32 {
                        let c = p.col - FOV_RADIUS + wc;
                        if c < 0 || c as usize >= grid.width() {
                            continue;
                        }
                        let k = (wr * FOV as i32 + wc) as usize;
                        if k != 40
                            && slot
                                .occupancy
                                .agent_at(r as usize * grid.width() + c as usize)
                                .is_some()
                        {
                            mask |= 1u128 << k;
                        }
                    }
                }
                self.stats.passes_unshared += 1 + mask.count_ones() as u64;
                let h = &slot.hidden[i * hd..(i + 1) * hd];
                let la = slot.last_act[i];
                let key = (
                    i as u32,
                    loc(p.row, p.col),
                    mask,
                    la.map_or(255, |a| a as u8),
                    hidden_hash(h),
                );
                let item = match self.item_map.get(&key) {
                    Some(&it)
                        if &self.item_hidden[it as usize * hd..(it as usize + 1) * hd] == h =>
                    {
                        it
                    }
                    other => {
                        let it = self.items.len() as u32;
                        if other.is_none() {
                            self.item_map.insert(key, it);
                        }
                        self.items.push(Item {
                            agent: i as u32,
                            pos: p,
                            mask,
                            last_act: la,
                            first_pass: 0,
                            passes: 0,
                        });
                        self.item_hidden.extend_from_slice(h);
                        it
                    }
                };
                self.item_of.push(item);
                self.views.push((mask, 0, 0));
            }
        }

        let t1 = Instant::now();
        self.stats.seconds_views += (t1 - started).as_secs_f64();
        // 2. Passes of the distinct agents (cells in ascending order, the self pass first).
        for it in 0..self.items.len() {
            let mask = self.items[it].mask;
            let first = self.pass_cell.len();
            self.pass_cell.push(SELF);
            let mut m = mask;
            while m != 0 {
                self.pass_cell.push(m.trailing_zeros() as u8);
                m &= m - 1;
            }
            let x = &mut self.items[it];
            x.first_pass = first;
            x.passes = self.pass_cell.len() - first;
        }
        self.stats.agent_evaluations += self.items.len() as u64;
        self.stats.passes += self.pass_cell.len() as u64;
        let nshards = self.shards.len();
        for sh in &mut self.shards {
            sh.items.clear();
            sh.pass_f.clear();
            for t in &mut sh.todo {
                t.clear();
            }
            sh.l1_todo.clear();
        }
        for (it, x) in self.items.iter().enumerate() {
            self.shards[x.agent as usize % nshards]
                .items
                .push(it as u32);
        }
        // 3. Per shard (in parallel): cache lookups, then the encoder bottom-up, each layer one
        // matrix product over its missing patches.
        let (t2, t3) = {
            let (items, pass_cell) = (&self.items, &self.pass_cell);
            let net = &*net;
            let work = |sh: &mut Shard| -> [f64; 4] {
                let t = Instant::now();
                sh.schedule(items, pass_cell);
                let t_look = t.elapsed().as_secs_f64();
                sh.compute_l2(net, grid, fields);
                let t_l2 = t.elapsed().as_secs_f64();
                sh.compute_level(net, 2);
                let t_l3 = t.elapsed().as_secs_f64();
                sh.compute_level(net, 3);
                let t_l4 = t.elapsed().as_secs_f64();
                [t_look, t_l2 - t_look, t_l3 - t_l2, t_l4 - t_l3]
            };
            let times: Vec<[f64; 4]> = if nshards == 1 {
                vec![work(&mut self.shards[0])]
            } else {
                self.shards.par_iter_mut().map(work).collect()
            };
            // The slowest shard's time per phase (shards run side by side).
            let at = |k: usize| times.iter().map(|t| t[k]).fold(0.0, f64::max);
            for l in 0..3 {
                self.stats.seconds_layers[l] += at(l + 1);
            }
            (at(0), at(1) + at(2) + at(3))
        };
        self.stats.seconds_lookups += t2;
        self.stats.seconds_encoder += t3;
        // The F rows of every pass, in pass order.
        self.pass_f.resize(self.pass_cell.len(), 0);
        for sh in &self.shards {
            let mut k = 0;
            for &it in &sh.items {
                let x = &self.items[it as usize];
                self.pass_f[x.first_pass..x.first_pass + x.passes]
                    .copy_from_slice(&sh.pass_f[k..k + x.passes]);
                k += x.passes;
            }
        }
        let t3 = Instant::now();

        // 4. GRU and head for every pass of the distinct agents.
        let items_n = self.items.len();
        self.gh.resize(items_n * g3, 0.0);
        gemm_par(&self.item_hidden, items_n, &net.rec_hh, &mut self.gh);
        let passes = self.pass_cell.len();
        self.pass_h.resize(passes * hd, 0.0);
        {
            let shards = &self.shards;
            let (items, gh, ih) = (&self.items, &self.gh, &self.item_hidden);
            let (pass_f, zeros, rec_act) = (&self.pass_f, &self.zeros, &net.rec_act);
            let mut pass_item = Vec::with_capacity(passes);
            for (k, x) in items.iter().enumerate() {
                pass_item.extend(std::iter::repeat_n(k as u32, x.passes));
            }
            self.pass_h
                .par_chunks_mut(hd)
                .zip(pass_item.par_iter())
                .zip(pass_f.par_iter())
                .with_min_len(64)
                .for_each(|((out, &k), &fi)| {
                    let k = k as usize;
                    let extra = match items[k].last_act {
                        Some(a) => &rec_act[a.index() * g3..(a.index() + 1) * g3],
                        None => &zeros[..],
                    };
                    let f = &shards[items[k].agent as usize % shards.len()].levels[3];
                    math::gru(
                        f.row(fi),
                        extra,
                        &gh[k * g3..(k + 1) * g3],
                        &ih[k * hd..(k + 1) * hd],
                        out,
                    );
                });
        }
        let hn = net.head.n;
        self.pass_q.resize(passes * hn, 0.0);
        gemm_par(&self.pass_h, passes, &net.head, &mut self.pass_q);
        // The greedy action of every pass under every head (`[pass][head]`): the heads' state
        // values differ, so rounding can break a near-tie of two actions differently.
        self.pass_act.clear();
        self.pass_act.extend(
            self.pass_q
                .chunks_exact(hn)
                .flat_map(|row| (0..heads).map(move |h| argmax(&dueling(row, h)) as u8)),
        );

        let t4 = Instant::now();
        self.stats.seconds_gru += (t4 - t3).as_secs_f64();
        // 5. Per slot: outputs from the shared agents, then communication where the mask says so.
        let mut agent_base = 0;
        for slot in slots.iter_mut() {
            let n = slot.pos.len();
            slot.out.q.clear();
            slot.out.greedy.clear();
            slot.out.comm_pairs.clear();
            let mut edges: Vec<(u32, u32, u8)> = Vec::new();
            for i in 0..n {
                let it = &self.items[self.item_of[agent_base + i] as usize];
                let sp = it.first_pass;
                slot.hidden[i * hd..(i + 1) * hd]
                    .copy_from_slice(&self.pass_h[sp * hd..(sp + 1) * hd]);
                let q = dueling(&self.pass_q[sp * hn..(sp + 1) * hn], slot.head);
                slot.out.q.push(q);
                let act = |pass: usize| self.pass_act[pass * heads + slot.head];
                let self_act = act(sp);
                if it.passes > 1 {
                    // Passes in j order (the contract's row-major order), flagged where the
                    // greedy action changes.
                    self.seen.clear();
                    let p = it.pos;
                    for k in 1..it.passes {
                        let cell = self.pass_cell[sp + k];
                        if act(sp + k) != self_act {
                            let (wr, wc) = (cell as i32 / FOV as i32, cell as i32 % FOV as i32);
                            let q = Pos::new(p.row - FOV_RADIUS + wr, p.col - FOV_RADIUS + wc);
                            let j = slot
                                .occupancy
                                .agent_at(grid.index(q))
                                .expect("agent in view") as u32;
                            self.seen.push((j, cell));
                        }
                    }
                    self.seen.sort_unstable();
                    for &(j, cell) in &self.seen {
                        edges.push((i as u32, j, cell));
                    }
                }
            }
            for q in &slot.out.q {
                slot.out.greedy.push(Action::from_index(argmax(q)));
            }
            if !edges.is_empty() {
                self.stats.comm_steps += 1;
                slot.out
                    .comm_pairs
                    .extend(edges.iter().map(|&(i, j, _)| (i, j)));
                let changed = communicate(&net, slot.hidden, &edges);
                let mut hq = vec![0f32; changed.len() * hn];
                let mut rows = Vec::with_capacity(changed.len() * hd);
                for &t in &changed {
                    rows.extend_from_slice(&slot.hidden[t as usize * hd..(t as usize + 1) * hd]);
                }
                gemm(&rows, changed.len(), &net.head, &mut hq);
                for (k, &t) in changed.iter().enumerate() {
                    let q = dueling(&hq[k * hn..(k + 1) * hn], slot.head);
                    slot.out.q[t as usize] = q;
                    slot.out.greedy[t as usize] = Action::from_index(argmax(&q));
                }
            }
            agent_base += n;
        }

        self.stats.seconds_comm += t4.elapsed().as_secs_f64();
        self.step_count += 1;
        let held: usize = self
            .shards
            .iter()
            .flat_map(|s| s.levels.iter())
            .map(Level::cur_bytes)
            .sum();
        if self.step_count.is_multiple_of(GENERATION_STEPS) || held > self.cache_budget / 2 {
            for l in self.shards.iter_mut().flat_map(|s| s.levels.iter_mut()) {
                l.rotate();
            }
        }
        for k in 0..4 {
            self.stats.lookups[k] = self.shards.iter().map(|s| s.levels[k].lookups).sum();
            self.stats.computed[k] = self.shards.iter().map(|s| s.levels[k].misses).sum();
        }
        self.stats.seconds += started.elapsed().as_secs_f64();
        Ok(())
    }
}

impl Shard {
    /// Looks up every pass of this shard's items, scheduling the missing encoder work.
    ///
    /// A leave-one-out pass differs from the self pass only in the patches that contain the
    /// erased agent, so the others are taken from the self pass (looked up once, when first
    /// needed) instead of being looked up again: same rows, fewer hash lookups.
    fn schedule(&mut self, items: &[Item], pass_cell: &[u8]) {
        for k in 0..self.items.len() {
            let x = &items[self.items[k] as usize];
            let (agent, mask) = (x.agent, x.mask);
            let (r0, c0) = (x.pos.row - FOV_RADIUS, x.pos.col - FOV_RADIUS);
            let mut memo = Memo {
                agent,
                r0,
                c0,
                mask,
                l3: [NONE; 9],
                l2: [NONE; 25],
            };
            for &cell in &pass_cell[x.first_pass..x.first_pass + x.passes] {
                let (pm, erased) = if cell == SELF {
                    (mask, None)
                } else {
                    let (jr, jc) = (cell as usize / FOV, cell as usize % FOV);
                    (mask & !(1u128 << cell), Some((jr, jc)))
                };
                let (f, new) = self.levels[3].get(Key::new(agent, loc(r0, c0), pm));
                if new {
                    let mut kids = [0u32; 9];
                    for p in 0..3 {
                        for q in 0..3 {
                            kids[p * 3 + q] = if holds(erased, 7, p, q) {
                                self.level3(&mut memo, p, q, pm, erased)
                            } else {
                                if memo.l3[p * 3 + q] == NONE {
                                    memo.l3[p * 3 + q] = self.level3(&mut memo, p, q, mask, None);
                                }
                                memo.l3[p * 3 + q]
                            };
                        }
                    }
                    self.todo[3].push((f, kids));
                }
                self.pass_f.push(f);
            }
        }
    }

    /// The level-3 patch at view offset (p, q) under the view mask `vm` (the self mask or a
    /// leave-one-out mask that erased `erased`), with its level-2 kids shared the same way.
    fn level3(
        &mut self,
        memo: &mut Memo,
        p: usize,
        q: usize,
        vm: u128,
        erased: Option<(usize, usize)>,
    ) -> u32 {
        let (agent, r0, c0) = (memo.agent, memo.r0, memo.c0);
        let at = |a: usize, b: usize| (r0 + a as i32, c0 + b as i32);
        let (r, c) = at(p, q);
        let (idx, new) = self.levels[2].get(Key::new(agent, loc(r, c), window(vm, p, q, 7)));
        if new {
            let mut kids = [0u32; 9];
            for kh in 0..3 {
                for kw in 0..3 {
                    let (a, b) = (p + kh, q + kw);
                    let (rr, cc) = at(a, b);
                    kids[kh * 3 + kw] = if holds(erased, 5, a, b) {
                        self.level2(agent, rr, cc, window(vm, a, b, 5))
                    } else {
                        if memo.l2[a * 5 + b] == NONE {
                            memo.l2[a * 5 + b] =
                                self.level2(agent, rr, cc, window(memo.mask, a, b, 5));
                        }
                        memo.l2[a * 5 + b]
                    };
                }
            }
            self.todo[2].push((idx, kids));
        }
        idx
    }

    /// The level-2 patch of `agent` with corner (r, c) on the map and 5×5 agents bits `mask`,
    /// scheduled for [`Shard::compute_l2`] if missing.
    fn level2(&mut self, agent: u32, r: i32, c: i32, mask: u128) -> u32 {
        let (idx, new) = self.levels[1].get(Key::new(agent, loc(r, c), mask));
        if new {
            self.l1_todo.push((idx, agent, r, c, mask as u32));
        }
        idx
    }

    /// Level-2 patches from their 5×5 input patch. Layer 1 is computed on the fly (cheaper than a
    /// lookup): its input is binary, so its pre-activation is the bias plus the weights of the
    /// set inputs added in the product's order, bit for bit what [`gemm`] gives.
    fn compute_l2(&mut self, net: &NativeNet, grid: &Grid, fields: &GoalFields) {
        let todo = std::mem::take(&mut self.l1_todo);
        let (w1, b1) = (&net.enc0_kn, &net.enc0_bias);
        let layer = &net.enc[1];
        let (k, w) = (layer.k, layer.n);
        self.a.resize(CHUNK * k, 0.0);
        self.c.resize(CHUNK * w, 0.0);
        for chunk in todo.chunks(CHUNK) {
            for (row, &(_, agent, r, c, mask)) in self.a.chunks_exact_mut(k).zip(chunk) {
                // The 5x5 input cells: 6 channel bits each.
                let mut cells = [0u8; 25];
                for pr in 0..5 {
                    for pc in 0..5 {
                        let (rr, cc) = (r + pr as i32, c + pc as i32);
                        if rr < 0
                            || cc < 0
                            || rr as usize >= grid.height()
                            || cc as usize >= grid.width()
                        {
                            continue;
                        }
                        let mut v = (mask >> (pr * 5 + pc)) as u8 & 1;
                        let cell = rr as usize * grid.width() + cc as usize;
                        if grid.is_blocked_at(cell) {
                            v |= 2;
                        } else {
                            v |= fields.bits(agent as usize, cell) << 2;
                        }
                        cells[pr * 5 + pc] = v;
                    }
                }
                math::layer1_patch(&cells, w1, b1, row);
            }
            let m = chunk.len();
            gemm(&self.a, m, layer, &mut self.c);
            math::leaky_slice(&mut self.c[..m * w]);
            let l = &mut self.levels[1];
            for (k2, &(idx, ..)) in chunk.iter().enumerate() {
                let i = idx as usize * w;
                l.cur_data[i..i + w].copy_from_slice(&self.c[k2 * w..(k2 + 1) * w]);
            }
        }
        self.l1_todo = todo;
    }

    /// Level 2 or 3 from the nine level-below rows of each patch, in chunks that stay in cache.
    fn compute_level(&mut self, net: &NativeNet, level: usize) {
        let todo = std::mem::take(&mut self.todo[level]);
        let layer = &net.enc[level];
        let (k, w) = (layer.k, layer.n);
        let cin = k / 9;
        let g3 = net.rec_ih.n;
        self.a.resize(CHUNK * k, 0.0);
        self.c.resize(CHUNK * w, 0.0);
        let mut gi = vec![0f32; if level == 3 { CHUNK * g3 } else { 0 }];
        for chunk in todo.chunks(CHUNK) {
            let m = chunk.len();
            {
                let below = &self.levels[level - 1];
                for (row, (_, kids)) in self.a.chunks_exact_mut(k).zip(chunk) {
                    for (o, &kid) in kids.iter().enumerate() {
                        row[o * cin..(o + 1) * cin].copy_from_slice(below.row(kid));
                    }
                }
            }
            gemm(&self.a, m, layer, &mut self.c);
            math::leaky_slice(&mut self.c[..m * w]);
            if level == 3 {
                // Whole view: the encoder output goes straight through W_ih (with b_ih).
                gemm(&self.c, m, &net.rec_ih, &mut gi);
                let l = &mut self.levels[3];
                for (k2, &(idx, _)) in chunk.iter().enumerate() {
                    let i = idx as usize * g3;
                    l.cur_data[i..i + g3].copy_from_slice(&gi[k2 * g3..(k2 + 1) * g3]);
                }
            } else {
                let l = &mut self.levels[level];
                for (k2, &(idx, _)) in chunk.iter().enumerate() {
                    let i = idx as usize * w;
                    l.cur_data[i..i + w].copy_from_slice(&self.c[k2 * w..(k2 + 1) * w]);
                }
            }
        }
        self.todo[level] = todo;
    }
}

/// The dueling head: `q = (state + adv) − mean(adv)` from `[adv | state_0 | …]`, with state
/// value `head`.
#[inline]
fn dueling(row: &[f32], head: usize) -> QValues {
    let mut sum = 0f32;
    for &a in &row[..ACTIONS] {
        sum += a;
    }
    let mean = sum / ACTIONS as f32;
    let s = row[ACTIONS + head];
    std::array::from_fn(|a| (s + row[a]) - mean)
}

/// The request and reply layers on the active edges `(i, j, cell)` ("i needs j", row-major);
/// updates `hidden` (`N × H`) in place and returns the agents whose state changed, ascending.
fn communicate(net: &NativeNet, hidden: &mut [f32], edges: &[(u32, u32, u8)]) -> Vec<u32> {
    let mut changed: Vec<u32> = Vec::new();
    let req: Vec<(u32, u32, u8)> = edges.to_vec();
    let rep: Vec<(u32, u32, u8)> = edges.iter().map(|&(i, j, c)| (j, i, c)).collect();
    for (layer, e) in [(&net.comm[0], &req), (&net.comm[1], &rep)] {
        let rcv = comm_layer(net, layer, hidden, e);
        changed.extend(rcv);
    }
    changed.sort_unstable();
    changed.dedup();
    changed
}

/// One CommLayer over edges `(sender, receiver, cell)` in the contract's order; returns the
/// receivers (ascending).
fn comm_layer(
    net: &NativeNet,
    l: &CommLayer,
    hidden: &mut [f32],
    edges: &[(u32, u32, u8)],
) -> Vec<u32> {
    let (hd, m, nh) = (net.hidden, net.msg, net.heads);
    let dh = m / nh;
    let mut senders: Vec<u32> = edges.iter().map(|e| e.0).collect();
    senders.sort_unstable();
    senders.dedup();
    let mut receivers: Vec<u32> = edges.iter().map(|e| e.1).collect();
    receivers.sort_unstable();
    receivers.dedup();
    let pos_of = |v: &[u32], x: u32| v.binary_search(&x).expect("present");
    let norm = |ids: &[u32]| -> Vec<f32> {
        let mut out = vec![0f32; ids.len() * hd];
        for (k, &a) in ids.iter().enumerate() {
            let a = a as usize;
            math::layer_norm(
                &hidden[a * hd..(a + 1) * hd],
                &l.norm1.0,
                &l.norm1.1,
                &mut out[k * hd..(k + 1) * hd],
            );
        }
        out
    };
    let hs = norm(&senders);
    let hr = norm(&receivers);
    let mut kv = vec![0f32; senders.len() * 2 * m];
    gemm(&hs, senders.len(), &l.kv, &mut kv);
    let mut q = vec![0f32; receivers.len() * m];
    gemm(&hr, receivers.len(), &l.query, &mut q);
    // Scores per edge and head.
    let ne = edges.len();
    let mut score = vec![0f32; ne * nh];
    let mut vals = vec![0f32; ne * m];
    for (e, &(s, t, cell)) in edges.iter().enumerate() {
        let (si, ti) = (pos_of(&senders, s), pos_of(&receivers, t));
        let kvs = &kv[si * 2 * m..(si + 1) * 2 * m];
        let tab = &l.table[cell as usize * 2 * m..(cell as usize + 1) * 2 * m];
        let qt = &q[ti * m..(ti + 1) * m];
        for h in 0..nh {
            let mut dot = 0f32;
            for d in h * dh..(h + 1) * dh {
                dot += qt[d] * (kvs[d] + tab[d]);
            }
            score[e * nh + h] = dot / l.sqrt_dh;
        }
        for d in 0..m {
            vals[e * m + d] = kvs[m + d] + tab[m + d];
        }
    }
    let r = receivers.len();
    let mut mx = vec![f32::MIN; r * nh];
    for (e, &(_, t, _)) in edges.iter().enumerate() {
        let ti = pos_of(&receivers, t);
        for h in 0..nh {
            mx[ti * nh + h] = mx[ti * nh + h].max(score[e * nh + h]);
        }
    }
    let mut ex = vec![0f32; ne * nh];
    for (e, &(_, t, _)) in edges.iter().enumerate() {
        let ti = pos_of(&receivers, t);
        for h in 0..nh {
            ex[e * nh + h] = score[e * nh + h] - mx[ti * nh + h];
        }
    }
    math::exp_slice(&mut ex);
    let mut den = vec![0f32; r * nh];
    for (e, &(_, t, _)) in edges.iter().enumerate() {
        let ti = pos_of(&receivers, t);
        for h in 0..nh {
            den[ti * nh + h] += ex[e * nh + h];
        }
    }
    let mut agg = vec![0f32; r * m];
    for (e, &(_, t, _)) in edges.iter().enumerate() {
        let ti = pos_of(&receivers, t);
        for h in 0..nh {
            let w = ex[e * nh + h] / den[ti * nh + h].max(f32::MIN_POSITIVE);
            for d in h * dh..(h + 1) * dh {
                agg[ti * m + d] += vals[e * m + d] * w;
            }
        }
    }
    let mut agg2 = vec![0f32; r * m];
    gemm(&agg, r, &l.head_agg, &mut agg2);
    let g3 = 3 * hd;
    let mut hrows = Vec::with_capacity(r * hd);
    for &t in &receivers {
        hrows.extend_from_slice(&hidden[t as usize * hd..(t as usize + 1) * hd]);
    }
    let zeros = vec![0f32; g3];
    let gru = |x: &[f32], h: &[f32], w: &(Packed, Packed)| -> Vec<f32> {
        let mut gi = vec![0f32; r * g3];
        gemm(x, r, &w.0, &mut gi);
        let mut gh = vec![0f32; r * g3];
        gemm(h, r, &w.1, &mut gh);
        let mut out = vec![0f32; r * hd];
        for k in 0..r {
            math::gru(
                &gi[k * g3..(k + 1) * g3],
                &zeros,
                &gh[k * g3..(k + 1) * g3],
                &h[k * hd..(k + 1) * hd],
                &mut out[k * hd..(k + 1) * hd],
            );
        }
        out
    };
    let o1 = gru(&agg2, &hrows, &l.gru1);
    let mut ln2 = vec![0f32; r * hd];
    for k in 0..r {
        math::layer_norm(
            &o1[k * hd..(k + 1) * hd],
            &l.norm2.0,
            &l.norm2.1,
            &mut ln2[k * hd..(k + 1) * hd],
        );
    }
    let ffw = l.ff0.n;
    let mut f0 = vec![0f32; r * ffw];
    gemm(&ln2, r, &l.ff0, &mut f0);
    for v in &mut f0 {
        *v = v.max(0.0);
    }
    let mut f2 = vec![0f32; r * hd];
    gemm(&f0, r, &l.ff2, &mut f2);
    let o = gru(&f2, &o1, &l.gru2);
    for (k, &t) in receivers.iter().enumerate() {
        hidden[t as usize * hd..(t as usize + 1) * hd].copy_from_slice(&o[k * hd..(k + 1) * hd]);
    }
    receivers
}

/// A [`Policy`] on the native engine for one episode at a time (`run_member`, replays). Gives
/// exactly what a batched ensemble step gives the same member.
pub struct NativePolicy<'f> {
    eval: Evaluator,
    fields: &'f GoalFields,
    hidden: Vec<f32>,
}

impl<'f> NativePolicy<'f> {
    pub fn new(net: Arc<NativeNet>, fields: &'f GoalFields) -> NativePolicy<'f> {
        NativePolicy {
            eval: Evaluator::new(net),
            fields,
            hidden: Vec::new(),
        }
    }

    /// See [`Evaluator::with_cache_budget`].
    pub fn with_cache_budget(mut self, bytes: usize) -> NativePolicy<'f> {
        self.eval = self.eval.with_cache_budget(bytes);
        self
    }

    pub fn stats(&self) -> &NetStats {
        &self.eval.stats
    }
}

impl Policy for NativePolicy<'_> {
    fn reset(&mut self, num_agents: usize) {
        self.eval.clear();
        self.hidden.clear();
        self.hidden.resize(num_agents * self.eval.net.hidden, 0.0);
    }

    fn step(&mut self, input: &StepInput<'_>, out: &mut NetOutput) -> Result<()> {
        let mut slots = [Slot {
            pos: input.pos,
            occupancy: input.occupancy,
            last_act: input.last_act,
            hidden: &mut self.hidden,
            out,
            head: 0,
        }];
        self.eval.step(input.grid, self.fields, &mut slots)
    }
}
