//! The (N, 4) position history that AEP's oscillation test reads (`loc_history` in `test.py`).
//!
//! Slot 0 is the newest entry. The reference starts every slot at the sentinel −42 and, while AEP
//! is on, shifts the history one place toward older slots and writes the step's final positions
//! into slot 0 once per step. The initial positions are never recorded (quirk 19).

use crate::grid::Pos;

/// Whether two sentinel (never written) slots compare equal in the oscillation test.
///
/// `true` is what the reference code does: it stores −42 in both coordinates and compares with
/// `==`, so at the very first step (all slots −42) `hist[0] == hist[2]` and `hist[1] == hist[3]`
/// hold for every agent and AEP can trigger at step 0. (The spec, §4.5, says "−42 entries never
/// match"; the code disagrees.) A sentinel never equals a real position, because positions are
/// never negative. Flip this to `false` if golden data ever says otherwise.
pub const SENTINELS_MATCH: bool = true;

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct History {
    /// Per agent, slots newest first; `None` = the −42 sentinel.
    slots: Vec<[Option<Pos>; 4]>,
}

#[inline]
fn same(a: Option<Pos>, b: Option<Pos>) -> bool {
    match (a, b) {
        (Some(x), Some(y)) => x == y,
        (None, None) => SENTINELS_MATCH,
        _ => false,
    }
}

impl History {
    /// All slots at the sentinel, as `test.py` starts each episode.
    pub fn new(n: usize) -> History {
        History {
            slots: vec![[None; 4]; n],
        }
    }

    /// A history with the given slots (newest first), e.g. to resume an episode mid-way.
    pub fn from_slots(slots: Vec<[Option<Pos>; 4]>) -> History {
        History { slots }
    }

    pub fn len(&self) -> usize {
        self.slots.len()
    }

    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// Agent `a`'s slots, newest first.
    pub fn slots(&self, a: usize) -> [Option<Pos>; 4] {
        self.slots[a]
    }

    /// The reference's test `(hist[a,0] == hist[a,2]) and (hist[a,1] == hist[a,3])`: the agent
    /// went back and forth between two cells (or stood still) over the last four steps.
    pub fn oscillating(&self, a: usize) -> bool {
        let h = &self.slots[a];
        same(h[0], h[2]) && same(h[1], h[3])
    }

    /// Shifts every agent's slots one place older and records `next` as the newest.
    pub fn push(&mut self, next: &[Pos]) {
        assert_eq!(next.len(), self.slots.len(), "one position per agent");
        for (h, &p) in self.slots.iter_mut().zip(next) {
            *h = [Some(p), h[0], h[1], h[2]];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn all_sentinels_count_as_oscillating() {
        let h = History::new(2);
        assert_eq!(h.oscillating(0), SENTINELS_MATCH);
        assert!(h.oscillating(1));
    }

    #[test]
    fn first_steps_then_real_oscillation() {
        let (a, b) = (Pos::new(1, 1), Pos::new(1, 2));
        let mut h = History::new(1);
        // After 1, 2, 3 pushes some slot pair mixes a sentinel with a position: never equal.
        h.push(&[a]);
        assert!(!h.oscillating(0));
        h.push(&[b]);
        assert!(!h.oscillating(0));
        h.push(&[a]);
        assert!(!h.oscillating(0)); // slots: a, b, a, -42 → 0==2 but 1 != 3
        h.push(&[b]);
        assert!(h.oscillating(0)); // b, a, b, a
        assert_eq!(h.slots(0), [Some(b), Some(a), Some(b), Some(a)]);
        h.push(&[Pos::new(0, 0)]);
        assert!(!h.oscillating(0));
        // Standing still for four steps also counts.
        let mut h = History::new(1);
        for _ in 0..4 {
            h.push(&[a]);
        }
        assert!(h.oscillating(0));
    }
}
