//! The n-gram tokeniser of the inverted index: which q-grams a signature's symbols yield. The
//! store writes and removes a take's postings with it, and the index reads them with it.

use crate::signature::GAP;

/// The q-grams of `symbols` with their start positions, leaving out any that holds a [`GAP`].
pub fn grams(symbols: &[u32], q: usize) -> impl Iterator<Item = (u32, &[u32])> + '_ {
    symbols
        .windows(q.max(1))
        .enumerate()
        .filter(|(_, g)| !g.contains(&GAP))
        .map(|(i, g)| (i as u32, g))
}
