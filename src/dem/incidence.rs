//! Per-particle incidence lists (compressed rows) of pair interactions.
//!
//! The force gather walks these lists in a fixed order, which is what makes the per-particle
//! sums bit-identical for any number of threads.

/// Marks an entry where the particle is the second member of the pair (the force acts with
/// the opposite sign).
pub const SECOND: u32 = 1 << 31;
/// Mask of the interaction index in an entry.
pub const INDEX: u32 = !SECOND;

/// Compressed rows: the interactions of particle `p` are
/// `entries[offsets[p]..offsets[p + 1]]`, ordered by interaction index.
#[derive(Clone, Debug, Default)]
pub struct Incidence {
    /// Row starts, length `n + 1`.
    pub offsets: Vec<u32>,
    /// Interaction index, with [`SECOND`] set where the particle is `pair[1]`.
    pub entries: Vec<u32>,
}

impl Incidence {
    /// Build from the pair list of `n` particles.
    pub fn build(n: usize, pairs: &[[u32; 2]]) -> Self {
        assert!(
            pairs.len() < INDEX as usize,
            "too many interactions for 31-bit ids"
        );
        let mut count = vec![0u32; n + 1];
        for p in pairs {
            count[p[0] as usize + 1] += 1;
            count[p[1] as usize + 1] += 1;
        }
        for k in 0..n {
            count[k + 1] += count[k];
        }
        let offsets = count.clone();
        let mut fill = count;
        let mut entries = vec![0u32; 2 * pairs.len()];
        // Interactions are visited in index order, so each row ends up sorted by index.
        for (b, p) in pairs.iter().enumerate() {
            let a = p[0] as usize;
            entries[fill[a] as usize] = b as u32;
            fill[a] += 1;
            let c = p[1] as usize;
            entries[fill[c] as usize] = b as u32 | SECOND;
            fill[c] += 1;
        }
        Self { offsets, entries }
    }

    /// Entries of particle `p`.
    #[inline]
    pub fn row(&self, p: usize) -> &[u32] {
        &self.entries[self.offsets[p] as usize..self.offsets[p + 1] as usize]
    }
}
