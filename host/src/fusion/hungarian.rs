//! Global nearest-neighbour assignment: the Hungarian method (Kuhn–Munkres with potentials,
//! O(n² m)) on a rectangular matrix of float costs, with a cost for leaving a row unassigned.
//!
//! Hand-written rather than `pathfinding::kuhn_munkres` because association costs are floats
//! (Mahalanobis distances) and the matrices are tiny (people in one view × nearby tracks):
//! scaling to integers would add rounding for nothing.

/// Cost of a forbidden pairing (outside the gate): larger than any real cost, finite so the
/// potentials stay finite.
pub const FORBIDDEN: f64 = 1e12;

/// Assigns rows to distinct columns minimising the total cost, where leaving a row
/// unassigned costs `unassigned`. `costs` is row-major, `rows × cols`; NaN counts as
/// forbidden, and pairs costing `unassigned` or more are never made.
///
/// Returns, per row, the column it got.
pub fn assign(costs: &[f64], rows: usize, cols: usize, unassigned: f64) -> Vec<Option<usize>> {
    if rows == 0 {
        return Vec::new();
    }
    if cols == 0 || costs.len() != rows * cols {
        return vec![None; rows];
    }
    // Augment with one private "unassigned" column per row, so every row has a way out and
    // the matrix is rows × (cols + rows), never taller than wide.
    let m = cols + rows;
    let cost = |i: usize, j: usize| -> f64 {
        if j < cols {
            let c = costs[i * cols + j];
            if c.is_nan() || c >= unassigned {
                FORBIDDEN
            } else {
                c
            }
        } else if j - cols == i {
            unassigned
        } else {
            FORBIDDEN
        }
    };
    // 1-based potentials and matching, as in the classic formulation; index 0 is the
    // virtual start column.
    let mut u = vec![0.0f64; rows + 1];
    let mut v = vec![0.0f64; m + 1];
    let mut p = vec![0usize; m + 1];
    let mut way = vec![0usize; m + 1];
    for i in 1..=rows {
        p[0] = i;
        let mut j0 = 0usize;
        let mut minv = vec![f64::INFINITY; m + 1];
        let mut used = vec![false; m + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0usize;
            for j in 1..=m {
                if used[j] {
                    continue;
                }
                let cur = cost(i0 - 1, j - 1) - u[i0] - v[j];
                if cur < minv[j] {
                    minv[j] = cur;
                    way[j] = j0;
                }
                if minv[j] < delta {
                    delta = minv[j];
                    j1 = j;
                }
            }
            if j1 == 0 {
                // Cannot happen with finite costs (the private column is always free);
                // stop rather than loop.
                break;
            }
            for j in 0..=m {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out = vec![None; rows];
    for (j, &i) in p.iter().enumerate().take(cols + 1).skip(1) {
        if i > 0 && cost(i - 1, j - 1) < unassigned {
            out[i - 1] = Some(j - 1);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn total(costs: &[f64], cols: usize, a: &[Option<usize>], unassigned: f64) -> f64 {
        a.iter()
            .enumerate()
            .map(|(i, c)| c.map_or(unassigned, |j| costs[i * cols + j]))
            .sum()
    }

    /// Exhaustive optimum over all partial injective assignments.
    fn brute(costs: &[f64], rows: usize, cols: usize, unassigned: f64) -> f64 {
        fn go(i: usize, rows: usize, cols: usize, c: &[f64], un: f64, used: &mut Vec<bool>) -> f64 {
            if i == rows {
                return 0.0;
            }
            let mut best = un + go(i + 1, rows, cols, c, un, used);
            for j in 0..cols {
                if !used[j] && c[i * cols + j] < un {
                    used[j] = true;
                    best = best.min(c[i * cols + j] + go(i + 1, rows, cols, c, un, used));
                    used[j] = false;
                }
            }
            best
        }
        go(0, rows, cols, costs, unassigned, &mut vec![false; cols])
    }

    #[test]
    fn known_square_case() {
        // The optimum is the anti-diagonal-ish 1 + 2 + 2 = 5 (greedy would take the 0 and pay 9).
        let c = [4.0, 1.0, 3.0, 2.0, 0.0, 5.0, 3.0, 2.0, 2.0];
        let a = assign(&c, 3, 3, 100.0);
        assert_eq!(a, vec![Some(1), Some(0), Some(2)]);
        assert_eq!(total(&c, 3, &a, 100.0), 5.0);
    }

    #[test]
    fn gate_leaves_rows_unassigned() {
        let c = [1.0, 50.0, 50.0, 2.0, 50.0, 50.0];
        // Three rows, two columns; the third row has nothing within the gate of 10.
        let a = assign(&c, 3, 2, 10.0);
        assert_eq!(a, vec![Some(0), Some(1), None]);
        assert_eq!(assign(&[f64::NAN], 1, 1, 10.0), vec![None]);
        assert_eq!(assign(&[], 0, 3, 10.0), Vec::<Option<usize>>::new());
        assert_eq!(assign(&[], 2, 0, 10.0), vec![None, None]);
    }

    #[test]
    fn matches_brute_force_on_random_matrices() {
        let mut s = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..300 {
            let rows = 1 + (next() * 5.0) as usize;
            let cols = 1 + (next() * 5.0) as usize;
            let c: Vec<f64> = (0..rows * cols).map(|_| next() * 10.0).collect();
            let un = 2.0 + next() * 8.0;
            let a = assign(&c, rows, cols, un);
            let mut seen = vec![false; cols];
            for j in a.iter().flatten() {
                assert!(!seen[*j], "column used twice");
                seen[*j] = true;
            }
            let got = total(&c, cols, &a, un);
            let want = brute(&c, rows, cols, un);
            assert!((got - want).abs() < 1e-9, "{got} vs {want} for {c:?}");
        }
    }
}
