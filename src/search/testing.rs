//! Test support for the filter and the matcher: random symbol strings shaped like signatures,
//! queries cut from them with edits, and the postings a set of strings would have.

use crate::search::ngram;
use crate::signature::GAP;
use crate::store::TakeId;
use proptest::prelude::*;
use std::collections::HashMap;

/// Symbol strings: adjacent symbols distinct, as in a signature; an occasional gap.
pub fn symbols(alphabet: u32, len: std::ops::Range<usize>) -> impl Strategy<Value = Vec<u32>> {
    prop::collection::vec((0..alphabet, 0..30u32), len).prop_map(move |v| {
        let mut out: Vec<u32> = Vec::new();
        for (s, g) in v {
            let s = if g == 0 { GAP } else { s };
            if out.last() != Some(&s) {
                out.push(s);
            }
        }
        out
    })
}

/// A query: a substring of `text` with up to `edits` random edits, or unrelated symbols.
pub fn mutate(text: &[u32], start: usize, len: usize, edits: &[(u8, u32)]) -> Vec<u32> {
    let s = start.min(text.len());
    let mut q: Vec<u32> = text[s..(s + len).min(text.len())].to_vec();
    for &(kind, v) in edits {
        let at = (v as usize) % (q.len() + 1);
        match kind % 3 {
            0 if at < q.len() => q[at] = v % 7,
            1 => q.insert(at, v % 7),
            _ if at < q.len() => {
                q.remove(at);
            }
            _ => {}
        }
    }
    q
}

/// The postings of `texts` (take `t` is `texts[t]`) for `q`-grams: gram → (take, position).
pub fn postings_of(texts: &[Vec<u32>], q: usize) -> HashMap<Vec<u32>, Vec<(TakeId, u32)>> {
    let mut p: HashMap<Vec<u32>, Vec<(TakeId, u32)>> = HashMap::new();
    for (t, text) in texts.iter().enumerate() {
        for (pos, g) in ngram::grams(text, q) {
            p.entry(g.to_vec()).or_default().push((t as TakeId, pos));
        }
    }
    p
}
