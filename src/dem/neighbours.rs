//! Cell-list neighbour search. Results are sorted by `(i, j)` with `i < j`, and do not depend
//! on the number of threads.

use super::particles::Particles;
use crate::util::bounding_box;
use glam::DVec3;
use rayon::prelude::*;

/// A uniform grid of cells over the particles' bounding box, particles binned by cell.
pub(crate) struct CellGrid {
    origin: DVec3,
    inv_cell: f64,
    dims: [usize; 3],
    cell_start: Vec<u32>,
    cell_particles: Vec<u32>,
}

impl CellGrid {
    /// Bin `positions` into cells of at least `cell` edge length.
    pub fn new(positions: &[DVec3], cell: f64) -> Self {
        let n = positions.len();
        let (lo, hi) = bounding_box(positions);
        // An extent that overflows (points near ±f64::MAX) is treated as the largest finite.
        let extent = (hi - lo)
            .max(DVec3::splat(cell))
            .min(DVec3::splat(f64::MAX));
        let mut cell = cell;
        // Keep the grid at most ~8 cells per particle so sparse scenes stay cheap. The bound
        // on the loop is past the ~3 200 growths that span the whole f64 range.
        for _ in 0..4096 {
            let d = (extent / cell).floor() + DVec3::ONE;
            if d.x * d.y * d.z <= (8 * n.max(1)) as f64 + 27.0 {
                break;
            }
            cell *= 1.25;
        }
        let dims = [
            (extent.x / cell).floor() as usize + 1,
            (extent.y / cell).floor() as usize + 1,
            (extent.z / cell).floor() as usize + 1,
        ];
        let mut grid = Self {
            origin: lo,
            inv_cell: 1.0 / cell,
            dims,
            cell_start: vec![0; dims[0] * dims[1] * dims[2] + 1],
            cell_particles: vec![0; n],
        };
        let cells: Vec<u32> = positions
            .par_iter()
            .with_min_len(4096)
            .map(|p| grid.cell_of(*p) as u32)
            .collect();
        for &c in &cells {
            grid.cell_start[c as usize + 1] += 1;
        }
        for k in 0..grid.cell_start.len() - 1 {
            grid.cell_start[k + 1] += grid.cell_start[k];
        }
        let mut fill = grid.cell_start.clone();
        for (i, &c) in cells.iter().enumerate() {
            grid.cell_particles[fill[c as usize] as usize] = i as u32;
            fill[c as usize] += 1;
        }
        grid
    }

    fn coords(&self, p: DVec3) -> [usize; 3] {
        let q = (p - self.origin) * self.inv_cell;
        [
            (q.x.max(0.0) as usize).min(self.dims[0] - 1),
            (q.y.max(0.0) as usize).min(self.dims[1] - 1),
            (q.z.max(0.0) as usize).min(self.dims[2] - 1),
        ]
    }

    fn cell_of(&self, p: DVec3) -> usize {
        let [x, y, z] = self.coords(p);
        (z * self.dims[1] + y) * self.dims[0] + x
    }

    /// Call `visit(j)` for every particle in the 27 cells around `p`.
    #[inline]
    pub fn for_each_near(&self, p: DVec3, mut visit: impl FnMut(usize)) {
        let [cx, cy, cz] = self.coords(p);
        for z in cz.saturating_sub(1)..=(cz + 1).min(self.dims[2] - 1) {
            for y in cy.saturating_sub(1)..=(cy + 1).min(self.dims[1] - 1) {
                let row = (z * self.dims[1] + y) * self.dims[0];
                let x0 = row + cx.saturating_sub(1);
                let x1 = row + (cx + 1).min(self.dims[0] - 1);
                let start = self.cell_start[x0] as usize;
                let end = self.cell_start[x1 + 1] as usize;
                for &j in &self.cell_particles[start..end] {
                    visit(j as usize);
                }
            }
        }
    }
}

const PAIR_CHUNK: usize = 1024;

/// Pairs `(i, j)`, `i < j`, accepted by `accept(i, j, distance²)`, sorted by `(i, j)`.
/// `max_cutoff` must bound every accepted distance.
pub(crate) fn search_pairs<T, F>(
    positions: &[DVec3],
    max_cutoff: f64,
    accept: F,
) -> Vec<([u32; 2], T)>
where
    T: Send,
    F: Fn(usize, usize, f64) -> Option<T> + Sync,
{
    let n = positions.len();
    if n < 2 {
        return Vec::new();
    }
    let grid = CellGrid::new(positions, max_cutoff);
    let cut2 = max_cutoff * max_cutoff;
    let chunks: Vec<Vec<([u32; 2], T)>> = (0..n.div_ceil(PAIR_CHUNK))
        .into_par_iter()
        .map(|c| {
            let mut out = Vec::new();
            let mut near: Vec<(u32, T)> = Vec::new();
            for i in c * PAIR_CHUNK..((c + 1) * PAIR_CHUNK).min(n) {
                let pi = positions[i];
                near.clear();
                grid.for_each_near(pi, |j| {
                    if j > i {
                        let d2 = (pi - positions[j]).length_squared();
                        if d2 < cut2 {
                            if let Some(v) = accept(i, j, d2) {
                                near.push((j as u32, v));
                            }
                        }
                    }
                });
                near.sort_unstable_by_key(|e| e.0);
                out.extend(near.drain(..).map(|(j, v)| ([i as u32, j], v)));
            }
            out
        })
        .collect();
    chunks.into_iter().flatten().collect()
}

/// Pairs whose centre distance is below `cutoff(r_i, r_j)`, sorted by `(i, j)`.
pub fn pairs_within(
    particles: &Particles,
    cutoff: impl Fn(f64, f64) -> f64 + Sync,
) -> Vec<[u32; 2]> {
    let r_max = particles.radius.iter().cloned().fold(0.0, f64::max);
    let max_cut = cutoff(r_max, r_max);
    let rad = &particles.radius;
    search_pairs(&particles.position, max_cut, |i, j, d2| {
        let c = cutoff(rad[i], rad[j]);
        (d2 < c * c).then_some(())
    })
    .into_iter()
    .map(|(p, _)| p)
    .collect()
}

/// Pairs of spheres whose gap `d − r_i − r_j` is below `gap`, sorted.
pub fn pairs_within_radii(positions: &[DVec3], radii: &[f64], gap: f64) -> Vec<(usize, usize)> {
    let r_max = radii.iter().cloned().fold(0.0, f64::max);
    search_pairs(positions, 2.0 * r_max + gap, |i, j, d2| {
        let c = radii[i] + radii[j] + gap;
        (d2 < c * c).then_some(())
    })
    .into_iter()
    .map(|(p, _)| (p[0] as usize, p[1] as usize))
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::Rng;

    #[test]
    fn cell_list_equals_brute_force() {
        let mut rng = Rng::new(7);
        let pts: Vec<DVec3> = (0..700)
            .map(|_| {
                DVec3::new(
                    rng.range(0.0, 1.0),
                    rng.range(0.0, 2.0),
                    rng.range(0.0, 0.5),
                )
            })
            .collect();
        let cut = 0.13;
        let got: Vec<[u32; 2]> = search_pairs(&pts, cut, |_, _, _| Some(()))
            .into_iter()
            .map(|p| p.0)
            .collect();
        let mut want = Vec::new();
        for i in 0..pts.len() {
            for j in i + 1..pts.len() {
                if (pts[i] - pts[j]).length_squared() < cut * cut {
                    want.push([i as u32, j as u32]);
                }
            }
        }
        assert_eq!(got, want);
    }
}
