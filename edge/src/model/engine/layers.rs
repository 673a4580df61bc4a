//! The engine's layers on plain f32 slices: matrix products through the `gemm` crate (its
//! kernels are chosen at run time: AVX2/FMA or AVX-512 on x86-64, NEON on aarch64), 3x3
//! convolutions as shifted rows and one product, the LSTM cell, and the fused bias + ReLU.
//!
//! Feature maps are channel-major over the batch, `(C, B, H, W)`: a convolution over every
//! item of the batch is then one product `(Cout, Cin*9) x (Cin*9, B*H*W)`.

use gemm::{gemm, Parallelism};

use crate::model::conv::shifted_rows;

/// `dst (m, n) = a (m, k) x b (k, n)`: `a` and `dst` row-major, `b` given by its row and
/// column strides (so a transposed weight is read in place).
///
/// # Panics
/// Slices too short for the sizes (the engine sizes every buffer from the configuration).
#[allow(clippy::too_many_arguments)]
fn matmul(
    dst: &mut [f32],
    a: &[f32],
    b: &[f32],
    (m, k, n): (usize, usize, usize),
    b_rs: usize,
    b_cs: usize,
) {
    assert!(dst.len() >= m * n && a.len() >= m * k);
    if m == 0 || n == 0 {
        return;
    }
    assert!(k == 0 || b.len() > (k - 1) * b_rs + (n - 1) * b_cs);
    // SAFETY: the asserts above keep every index that `gemm` forms from these sizes and
    // strides inside the three slices; `dst` is borrowed mutably, so it aliases neither input.
    unsafe {
        gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            a.as_ptr(),
            1,
            k as isize,
            b.as_ptr(),
            b_cs as isize,
            b_rs as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            Parallelism::None,
        );
    }
}

/// A dense layer, `y = x W^T + b`, weights (out, in) row-major.
pub(crate) struct Linear {
    pub(crate) weight: Vec<f32>,
    pub(crate) bias: Vec<f32>,
    pub(crate) ins: usize,
    pub(crate) outs: usize,
}

impl Linear {
    /// `y (rows, out) = x (rows, in) W^T + b`.
    pub(crate) fn forward(&self, x: &[f32], rows: usize, y: &mut [f32]) {
        matmul(y, x, &self.weight, (rows, self.ins, self.outs), 1, self.ins);
        for row in y[..rows * self.outs].chunks_mut(self.outs) {
            for (o, b) in row.iter_mut().zip(&self.bias) {
                *o += b;
            }
        }
    }
}

/// A 3x3 convolution (padding 1) followed by its bias and a ReLU; weights (Cout, Cin*9) with
/// column `c*9 + 3*ky + kx`, as candle stores (Cout, Cin, 3, 3).
pub(crate) struct Conv {
    pub(crate) weight: Vec<f32>,
    pub(crate) bias: Vec<f32>,
    pub(crate) cin: usize,
    pub(crate) cout: usize,
    /// For 8 output channels: the weights tap-major, the 8 channels' weights of each tap side
    /// by side (what the direct aarch64 kernel reads); empty otherwise.
    #[cfg_attr(not(target_arch = "aarch64"), allow(dead_code))]
    tap_major: Vec<f32>,
}

impl Conv {
    /// The layer from weights (Cout, Cin*9) and bias (Cout).
    pub(crate) fn new(weight: Vec<f32>, bias: Vec<f32>, cin: usize, cout: usize) -> Conv {
        let taps = cin * 9;
        let tap_major = if cout == 8 && weight.len() == cout * taps {
            let w = &weight;
            (0..taps)
                .flat_map(|t| (0..8).map(move |o| w[o * taps + t]))
                .collect()
        } else {
            Vec::new()
        };
        Conv {
            weight,
            bias,
            cin,
            cout,
            tap_major,
        }
    }

    /// `relu(conv(x) + b)` of `x` (Cin, items, H, W) into `y` (Cout, items, H, W); `cols` is
    /// scratch for the shifted rows.
    pub(crate) fn forward_relu(
        &self,
        x: &[f32],
        (items, h, w): (usize, usize, usize),
        cols: &mut Vec<f32>,
        y: &mut Vec<f32>,
    ) {
        let hw = h * w;
        let n = items * hw;
        let k = self.cin * 9;
        // On aarch64 the 8-channel convolutions (the localisation network's) run direct:
        // `gemm` ran them at under one multiply-add per instruction there.
        #[cfg(target_arch = "aarch64")]
        if self.cout == 8 && w % 4 == 0 {
            self.forward_relu_narrow(x, (items, h, w), cols, y);
            return;
        }
        // Every element is written below (the padding too).
        cols.resize(k * n, 0.0);
        for (c, planes) in x[..self.cin * n].chunks(n).enumerate() {
            for (i, plane) in planes.chunks(hw).enumerate() {
                shifted_rows(plane, h, w, &mut cols[c * 9 * n + i * hw..], n);
            }
        }
        y.resize(self.cout * n, 0.0);
        matmul(y, &self.weight, cols, (self.cout, k, n), n, 1);
        for (row, &b) in y.chunks_mut(n).zip(&self.bias) {
            for o in row {
                *o = (*o + b).max(0.0);
            }
        }
    }
}

#[cfg(target_arch = "aarch64")]
impl Conv {
    /// [`Conv::forward_relu`] for 8 output channels and a width divisible by 4, directly
    /// from a zero-padded copy of each input plane (in `pad`): tiles of 8 channels by 4
    /// pixels, each tap one 4-pixel load, its 8 weights in two registers and 8 by-element
    /// fused multiply-adds.
    fn forward_relu_narrow(
        &self,
        x: &[f32],
        (items, h, w): (usize, usize, usize),
        pad: &mut Vec<f32>,
        y: &mut Vec<f32>,
    ) {
        use crate::model::conv::pad_plane;
        use std::arch::aarch64::*;
        let (hw, pw) = (h * w, w + 2);
        let pp = (h + 2) * pw;
        let n = items * hw;
        pad.resize(self.cin * items * pp, 0.0);
        for (plane, out) in x[..self.cin * n].chunks(hw).zip(pad.chunks_mut(pp)) {
            pad_plane(plane, h, w, out);
        }
        y.resize(8 * n, 0.0);
        let taps = self.cin * 9;
        let wt = &self.tap_major;
        // Every read below is inside these two buffers: a tap of output row r < h, column
        // x0 <= w - 4 reads padded row r + ky <= h + 1 at columns x0 + kx .. x0 + kx + 4 <= w + 2,
        // within plane (c, i) of pp = (h + 2)(w + 2) values; a tap's 8 weights end at 8 taps.
        assert!(pad.len() >= self.cin * items * pp && wt.len() == 8 * taps && w % 4 == 0);
        let (pad, wt) = (pad.as_ptr(), wt.as_ptr());
        for i in 0..items {
            for r in 0..h {
                for x0 in (0..w).step_by(4) {
                    // SAFETY: NEON is the aarch64 baseline; the loads stay inside `pad` and
                    // `wt` (asserted above), the store inside `y` (resized to 8 * n).
                    unsafe {
                        let mut acc = [vdupq_n_f32(0.0); 8];
                        for c in 0..self.cin {
                            let plane = pad.add((c * items + i) * pp + r * pw + x0);
                            for ky in 0..3 {
                                for kx in 0..3 {
                                    let xv = vld1q_f32(plane.add(ky * pw + kx));
                                    let wk = wt.add((c * 9 + 3 * ky + kx) * 8);
                                    let (lo, hi) = (vld1q_f32(wk), vld1q_f32(wk.add(4)));
                                    acc[0] = vfmaq_laneq_f32::<0>(acc[0], xv, lo);
                                    acc[1] = vfmaq_laneq_f32::<1>(acc[1], xv, lo);
                                    acc[2] = vfmaq_laneq_f32::<2>(acc[2], xv, lo);
                                    acc[3] = vfmaq_laneq_f32::<3>(acc[3], xv, lo);
                                    acc[4] = vfmaq_laneq_f32::<0>(acc[4], xv, hi);
                                    acc[5] = vfmaq_laneq_f32::<1>(acc[5], xv, hi);
                                    acc[6] = vfmaq_laneq_f32::<2>(acc[6], xv, hi);
                                    acc[7] = vfmaq_laneq_f32::<3>(acc[7], xv, hi);
                                }
                            }
                        }
                        for (o, a) in acc.iter().enumerate() {
                            let v = vmaxq_f32(
                                vaddq_f32(*a, vdupq_n_f32(self.bias[o])),
                                vdupq_n_f32(0.0),
                            );
                            let out = &mut y[o * n + i * hw + r * w + x0..][..4];
                            vst1q_f32(out.as_mut_ptr(), v);
                        }
                    }
                }
            }
        }
    }
}

/// 2x2 max-pooling of every H x W plane of `x` (`planes` of them) into `y`. The maps it pools
/// come out of a ReLU, so they hold no NaN and the window maximum is the value the training
/// code's first-maximum pooling keeps; taken here with `max`, which vectorises.
pub(crate) fn max_pool2(x: &[f32], planes: usize, (h, w): (usize, usize), y: &mut Vec<f32>) {
    let (hw, wo) = (h * w, w / 2);
    y.resize(planes * (h / 2) * wo, 0.0);
    for (plane, out) in x[..planes * hw].chunks(hw).zip(y.chunks_mut((h / 2) * wo)) {
        for (pair, o) in plane.chunks(2 * w).zip(out.chunks_mut(wo)) {
            let (top, bottom) = pair.split_at(w);
            for ((o, t), b) in o.iter_mut().zip(top.chunks(2)).zip(bottom.chunks(2)) {
                *o = t[0].max(t[1]).max(b[0].max(b[1]));
            }
        }
    }
}

/// Items' features out of a (C, items, S) map, item-major: row `i` is item i's `C * S` values
/// in (C, S) order, as a flattened (C, H, W) tensor.
pub(crate) fn item_rows(x: &[f32], (c, items, s): (usize, usize, usize), y: &mut Vec<f32>) {
    y.resize(items * c * s, 0.0);
    for ch in 0..c {
        for i in 0..items {
            let src = &x[(ch * items + i) * s..][..s];
            y[i * c * s + ch * s..][..s].copy_from_slice(src);
        }
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// The LSTM cell: weights (4h, in) and (4h, h), gate order i, f, g, o, a constant +1 on the
/// forget gate (as in training).
pub(crate) struct Lstm {
    pub(crate) w_ih: Linear,
    pub(crate) w_hh: Linear,
    pub(crate) hidden: usize,
}

impl Lstm {
    /// One step for `rows` items: `x` (rows, in), state `h` and `c` (rows, hidden) updated in
    /// place; `first` means there is no state yet (h = c = 0). `gates` and `rec` are scratch.
    pub(crate) fn step(
        &self,
        x: &[f32],
        rows: usize,
        first: bool,
        (h, c): (&mut [f32], &mut [f32]),
        (gates, rec): (&mut Vec<f32>, &mut Vec<f32>),
    ) {
        let n = self.hidden;
        gates.resize(rows * 4 * n, 0.0);
        self.w_ih.forward(x, rows, gates);
        if !first {
            rec.resize(rows * 4 * n, 0.0);
            matmul(rec, h, &self.w_hh.weight, (rows, n, 4 * n), 1, n);
            for (g, r) in gates.iter_mut().zip(rec.iter()) {
                *g += r;
            }
        }
        for r in 0..rows {
            let g = &gates[r * 4 * n..][..4 * n];
            let (hr, cr) = (&mut h[r * n..][..n], &mut c[r * n..][..n]);
            for u in 0..n {
                let i = sigmoid(g[u]);
                let f = sigmoid(g[n + u] + 1.0);
                let gg = g[2 * n + u].tanh();
                let o = sigmoid(g[3 * n + u]);
                cr[u] = if first { i * gg } else { f * cr[u] + i * gg };
                hr[u] = o * cr[u].tanh();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The direct NEON convolution of the localisation network's 8-channel shapes gives
    /// shifted rows times weights. Only on aarch64, the one target that takes that path
    /// (elsewhere both sides would be the same product); CI checks the engine there through
    /// `tests/arm_smoke.rs`.
    #[cfg(target_arch = "aarch64")]
    #[test]
    fn narrow_convolutions_are_the_product_ones() {
        for (cin, items, h, w) in [(2, 3, 24, 24), (8, 2, 12, 12)] {
            let cout = 8;
            let conv = Conv::new(
                (0..cout * cin * 9)
                    .map(|i| (i as f32 * 0.7).sin())
                    .collect(),
                (0..cout).map(|i| 0.1 * i as f32 - 0.3).collect(),
                cin,
                cout,
            );
            let x: Vec<f32> = (0..cin * items * h * w)
                .map(|i| (i as f32 * 0.13).cos())
                .collect();
            let (hw, k) = (h * w, cin * 9);
            let n = items * hw;
            let mut cols = vec![0f32; k * n];
            for (c, planes) in x.chunks(n).enumerate() {
                for (i, plane) in planes.chunks(hw).enumerate() {
                    shifted_rows(plane, h, w, &mut cols[c * 9 * n + i * hw..], n);
                }
            }
            let mut want = vec![0f32; cout * n];
            matmul(&mut want, &conv.weight, &cols, (cout, k, n), n, 1);
            for (row, &b) in want.chunks_mut(n).zip(&conv.bias) {
                for o in row {
                    *o = (*o + b).max(0.0);
                }
            }
            let (mut scratch, mut got) = (Vec::new(), Vec::new());
            conv.forward_relu(&x, (items, h, w), &mut scratch, &mut got);
            assert!(want.iter().any(|&v| v > 0.5) && want.contains(&0.0));
            for (p, (a, b)) in want.iter().zip(&got).enumerate() {
                assert!(
                    (a - b).abs() < 1e-5,
                    "{cin} -> 8, {h}x{w}, output {p}: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn matmul_matches_the_definition_for_a_transposed_operand() {
        let (m, k, n) = (3, 5, 4);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        // b given as its transpose, (n, k) row-major.
        let bt: Vec<f32> = (0..n * k).map(|i| (i as f32 * 0.11).cos()).collect();
        let mut y = vec![f32::NAN; m * n];
        matmul(&mut y, &a, &bt, (m, k, n), 1, k);
        for i in 0..m {
            for j in 0..n {
                let want: f32 = (0..k).map(|t| a[i * k + t] * bt[j * k + t]).sum();
                assert!((y[i * n + j] - want).abs() < 1e-5, "({i}, {j})");
            }
        }
    }
}
