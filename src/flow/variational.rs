//! Variational refinement of DIS (Kroeger et al., ECCV 2016, section 2.2), as OpenCV's
//! `VariationalRefinement` implements it: an energy of a colour-constancy data term
//! (weight δ), a gradient-constancy term (weight γ) and a smoothness term on the flow
//! gradient (weight α), all with the robust penalty Ψ(s²) = sqrt(s² + ε²), each data term
//! normalised by its image-gradient magnitude (+ ζ²). Frame 1 is warped once with the
//! initial flow; the flow increment is then found by lagged-diffusivity fixed-point
//! iterations, each solving the linearised Euler-Lagrange equations with red-black
//! successive over-relaxation (SOR, relaxation factor ω).
//!
//! Kept from OpenCV because they change the result: derivatives are `[-1, 0, 1]`
//! differences (twice the slope) on the mean of frame 0 and warped frame 1, borders
//! replicate, and the smoothness weight of a pixel is used for the edges to its right
//! and below. Red-black ordering makes every half-sweep order-independent, so rows are
//! computed in parallel with bit-identical results.

use super::gray::{floor_f32, GrayImage};
use super::par::{for_each_row, use_parallel};
use super::FlowError;
use crate::frame::{FlowField, Plane};

/// Parameters of the variational refinement (OpenCV's `VariationalRefinement` and the
/// values `DISOpticalFlow` sets on it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VariationalParams {
    /// Outer fixed-point iterations (0 disables the refinement).
    pub fixed_point_iterations: usize,
    /// Inner red-black SOR iterations per fixed-point iteration.
    pub sor_iterations: usize,
    /// SOR relaxation factor ω, in (0, 2).
    pub omega: f32,
    /// Smoothness weight α.
    pub alpha: f32,
    /// Colour-constancy weight δ.
    pub delta: f32,
    /// Gradient-constancy weight γ.
    pub gamma: f32,
    /// Regulariser ζ of the data-term normalisation (ζ² is added to |∇I|²).
    pub zeta: f32,
    /// ε of the robust penalty sqrt(s² + ε²).
    pub epsilon: f32,
}

impl Default for VariationalParams {
    /// OpenCV's defaults: 5 fixed-point and 5 SOR iterations, ω = 1.6, α = 20, δ = 5,
    /// γ = 10, ζ = 0.1, ε = 0.001.
    fn default() -> Self {
        Self {
            fixed_point_iterations: 5,
            sor_iterations: 5,
            omega: 1.6,
            alpha: 20.0,
            delta: 5.0,
            gamma: 10.0,
            zeta: 0.1,
            epsilon: 0.001,
        }
    }
}

impl VariationalParams {
    /// Checks every value is in its valid range.
    pub fn validate(&self) -> Result<(), FlowError> {
        let bad = |name: &'static str, reason: &str| {
            Err(FlowError::BadParameter {
                name,
                reason: reason.to_owned(),
            })
        };
        if !(self.omega > 0.0 && self.omega < 2.0) {
            return bad("omega", "SOR needs 0 < omega < 2");
        }
        for (name, v) in [
            ("alpha", self.alpha),
            ("delta", self.delta),
            ("gamma", self.gamma),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(name, "must be finite and >= 0");
            }
        }
        if !(self.zeta.is_finite() && self.zeta > 0.0) {
            return bad("zeta", "must be finite and > 0");
        }
        if !(self.epsilon.is_finite() && self.epsilon > 0.0) {
            return bad("epsilon", "must be finite and > 0");
        }
        Ok(())
    }
}

/// Refines `flow` (forward flow of `gray0` towards `gray1`) in place: the standalone
/// form of the refinement DIS runs on every pyramid scale.
pub fn refine_flow(
    gray0: &Plane<u8>,
    gray1: &Plane<u8>,
    flow: &mut FlowField,
    params: &VariationalParams,
) -> Result<(), FlowError> {
    params.validate()?;
    for p in [
        (gray0.width, gray0.height, gray0.data.len()),
        (gray1.width, gray1.height, gray1.data.len()),
        (flow.width, flow.height, flow.data.len()),
    ] {
        if p.2 != p.0 * p.1 {
            return Err(FlowError::MalformedImage {
                width: p.0,
                height: p.1,
                len: p.2,
            });
        }
        if (p.0, p.1) != (gray0.width, gray0.height) {
            return Err(FlowError::SizeMismatch {
                width0: gray0.width,
                height0: gray0.height,
                width1: p.0,
                height1: p.1,
            });
        }
    }
    if gray0.is_empty() {
        return Err(FlowError::EmptyImage {
            width: gray0.width,
            height: gray0.height,
        });
    }
    refine(gray0, gray1, &mut flow.data, params);
    Ok(())
}

/// First derivatives of the linearisation (OpenCV's Ix, Iy, Iz); the second ones are
/// differences of these, taken where the constants are filled in.
struct Derivatives {
    ix: Vec<f32>,
    iy: Vec<f32>,
    iz: Vec<f32>,
}

/// `[-1, 0, 1]` difference along x with replicated borders.
fn diff_x(src: &[f32], w: usize) -> Vec<f32> {
    let mut out = vec![0f32; src.len()];
    for (o, s) in out.chunks_mut(w).zip(src.chunks(w)) {
        for x in 0..w {
            o[x] = s[(x + 1).min(w - 1)] - s[x.saturating_sub(1)];
        }
    }
    out
}

/// `[-1, 0, 1]` difference along y with replicated borders.
fn diff_y(src: &[f32], w: usize) -> Vec<f32> {
    let h = src.len() / w;
    let mut out = vec![0f32; src.len()];
    for (y, o) in out.chunks_mut(w).enumerate() {
        let up = &src[y.saturating_sub(1) * w..][..w];
        let down = &src[(y + 1).min(h - 1) * w..][..w];
        for ((o, &d), &u) in o.iter_mut().zip(down).zip(up) {
            *o = d - u;
        }
    }
    out
}

/// Frame 1 sampled bilinearly at `x + flow(x)`, borders replicated.
fn warp(i1: &GrayImage, flow: &[[f32; 2]]) -> Vec<f32> {
    let (w, h) = (i1.width, i1.height);
    let px = |x: isize, y: isize| -> f32 {
        let xc = x.clamp(0, w as isize - 1) as usize;
        let yc = y.clamp(0, h as isize - 1) as usize;
        f32::from(i1.data[yc * w + xc])
    };
    flow.iter()
        .enumerate()
        .map(|(p, f)| {
            let x = (p % w) as f32 + f[0];
            let y = (p / w) as f32 + f[1];
            let (x0, y0) = (floor_f32(x), floor_f32(y));
            let (ax, ay) = (x - x0, y - y0);
            let (xi, yi) = (x0 as isize, y0 as isize);
            let top = px(xi, yi) * (1.0 - ax) + px(xi + 1, yi) * ax;
            let bottom = px(xi, yi + 1) * (1.0 - ax) + px(xi + 1, yi + 1) * ax;
            top * (1.0 - ay) + bottom * ay
        })
        .collect()
}

impl Derivatives {
    /// Derivatives of the mean of frame 0 and warped frame 1, and their difference.
    fn new(i0: &GrayImage, i1: &GrayImage, flow: &[[f32; 2]]) -> Self {
        let w = i0.width;
        let warped = warp(i1, flow);
        let (mean, iz): (Vec<f32>, Vec<f32>) = i0
            .data
            .iter()
            .zip(&warped)
            .map(|(&a, &b)| (0.5 * f32::from(a) + 0.5 * b, b - f32::from(a)))
            .unzip();
        Self {
            ix: diff_x(&mean, w),
            iy: diff_y(&mean, w),
            iz,
        }
    }

    /// The data-term constants of the pixels of colour `c` in row `y` (`row`: the
    /// colour's row block of [`C_FIELDS`] fields).
    fn fill_row(&self, lay: RbLayout, zeta2: f32, y: usize, c: usize, row: &mut [f32]) {
        let (w, h, cols) = (lay.w, lay.h, lay.cols);
        let line = |yy: usize| yy * w..(yy + 1) * w;
        let (up, down) = (y.saturating_sub(1), (y + 1).min(h - 1));
        let (ix, ix_up, ix_dn) = (&self.ix[line(y)], &self.ix[line(up)], &self.ix[line(down)]);
        let (iy, iy_up, iy_dn) = (&self.iy[line(y)], &self.iy[line(up)], &self.iy[line(down)]);
        let (iz, iz_up, iz_dn) = (&self.iz[line(y)], &self.iz[line(up)], &self.iz[line(down)]);
        let x0 = RbLayout::first_x(y, c);
        for k in 0..lay.len(y, c) {
            let x = x0 + 2 * k;
            let (left, right) = (x.saturating_sub(1), (x + 1).min(w - 1));
            let (gx, gy) = (ix[x], iy[x]);
            let gxx = ix[right] - ix[left];
            let gxy = ix_dn[x] - ix_up[x];
            let gyy = iy_dn[x] - iy_up[x];
            let values = [
                gx,
                gy,
                iz[x],
                1.0 / (gx * gx + gy * gy + zeta2),
                gxx,
                gxy,
                gyy,
                iz[right] - iz[left],
                iz_dn[x] - iz_up[x],
                1.0 / (gxx * gxx + gxy * gxy + zeta2),
                1.0 / (gyy * gyy + gxy * gxy + zeta2),
            ];
            for (f, v) in values.into_iter().enumerate() {
                row[f * cols + k + 1] = v;
            }
        }
    }
}

/// Red-black ("checkerboard") storage: colour `c` holds the pixels with
/// `(x + y) % 2 == c`; pixel `(x, y)` sits in row `y + 1`, column `x / 2 + 1` of its
/// colour, with a zero border of one row and column all round. A plane of colour `c`
/// is a sequence of row blocks, each holding `fields` arrays of `cols` values side by
/// side. In row `y`, the left neighbour of column `k + 1` is column `k + x0` of the
/// other colour and the right neighbour column `k + x0 + 1` (`x0` = first x of the
/// colour in that row); the neighbours above and below are column `k + 1`.
#[derive(Clone, Copy)]
struct RbLayout {
    w: usize,
    h: usize,
    /// Columns of a colour row, border included.
    cols: usize,
}

impl RbLayout {
    fn new(w: usize, h: usize) -> Self {
        Self {
            w,
            h,
            cols: w.div_ceil(2) + 2,
        }
    }

    /// Column of the first pixel of colour `c` in image row `y`.
    #[inline]
    fn first_x(y: usize, c: usize) -> usize {
        (y + c) & 1
    }

    /// Number of pixels of colour `c` in image row `y`.
    #[inline]
    fn len(&self, y: usize, c: usize) -> usize {
        (self.w + 1 - Self::first_x(y, c)) / 2
    }

    /// A zeroed plane pair (both colours) of `fields` arrays per row block.
    fn planes(&self, fields: usize) -> [Vec<f32>; 2] {
        let n = (self.h + 2) * fields * self.cols;
        [vec![0f32; n], vec![0f32; n]]
    }

    /// Index of field `f` of pixel `(x, y)` in its colour plane of `fields` fields.
    #[cfg(test)]
    fn index(&self, fields: usize, f: usize, x: usize, y: usize) -> usize {
        ((y + 1) * fields + f) * self.cols + x / 2 + 1
    }

    /// The whole `cols`-long array of field `f` in padded row `rb_row` of a plane.
    #[inline]
    fn field<'a>(&self, plane: &'a [f32], fields: usize, rb_row: usize, f: usize) -> &'a [f32] {
        let start = (rb_row * fields + f) * self.cols;
        &plane[start..start + self.cols]
    }
}

/// Per-pixel constants of the linearised data terms.
const C_IX: usize = 0;
const C_IY: usize = 1;
const C_IZ: usize = 2;
/// 1 / (Ix² + Iy² + ζ²).
const C_INV_NORM: usize = 3;
const C_IXX: usize = 4;
const C_IXY: usize = 5;
const C_IYY: usize = 6;
const C_IXZ: usize = 7;
const C_IYZ: usize = 8;
/// 1 / (Ixx² + Ixy² + ζ²).
const C_INV_N1: usize = 9;
/// 1 / (Iyy² + Ixy² + ζ²).
const C_INV_N2: usize = 10;
const C_FIELDS: usize = 11;

/// The per-pixel linear system of one fixed-point iteration.
const S_INV_A11: usize = 0;
const S_A12: usize = 1;
const S_INV_A22: usize = 2;
const S_B1: usize = 3;
const S_B2: usize = 4;
/// Smoothness weight of the edge to the right neighbour (0 at the right border).
const S_WR: usize = 5;
/// Smoothness weight of the edge to the neighbour below (0 at the bottom border).
const S_WD: usize = 6;
const S_FIELDS: usize = 7;

/// Flow planes: u, v.
const F_U: usize = 0;
const F_V: usize = 1;
const F_FIELDS: usize = 2;

/// Refines `flow` in place (sizes already checked: all `i0.width × i0.height`).
pub(crate) fn refine(
    i0: &GrayImage,
    i1: &GrayImage,
    flow: &mut [[f32; 2]],
    params: &VariationalParams,
) {
    if params.fixed_point_iterations == 0 {
        return;
    }
    let (w, h) = (i0.width, i0.height);
    let parallel = use_parallel(w * h);
    let lay = RbLayout::new(w, h);
    let zeta2 = params.zeta * params.zeta;
    let interior = |fields: usize| fields * lay.cols..(h + 1) * fields * lay.cols;
    // Constants of the data terms and the initial flow, in red-black order.
    let mut consts = lay.planes(C_FIELDS);
    let mut initial = lay.planes(F_FIELDS);
    {
        let d = Derivatives::new(i0, i1, flow);
        let flow_in: &[[f32; 2]] = flow;
        for c in 0..2 {
            let rows = &mut consts[c][interior(C_FIELDS)];
            for_each_row(rows, C_FIELDS * lay.cols, parallel, |y, row| {
                d.fill_row(lay, zeta2, y, c, row);
            });
            let rows = &mut initial[c][interior(F_FIELDS)];
            for_each_row(rows, F_FIELDS * lay.cols, parallel, |y, row| {
                let x0 = RbLayout::first_x(y, c);
                let src = &flow_in[y * w..(y + 1) * w];
                let (u, v) = row.split_at_mut(lay.cols);
                for k in 0..lay.len(y, c) {
                    let f = src[x0 + 2 * k];
                    u[k + 1] = f[0];
                    v[k + 1] = f[1];
                }
            });
        }
    }
    let mut inc = lay.planes(F_FIELDS);
    let mut sys = lay.planes(S_FIELDS);
    for _ in 0..params.fixed_point_iterations {
        for (c, sys_c) in sys.iter_mut().enumerate() {
            let ctx = WeightRow {
                lay,
                c,
                initial: &initial,
                inc: &inc,
                alpha2: params.alpha / 2.0,
                eps2: params.epsilon * params.epsilon,
            };
            for_each_row(
                &mut sys_c[interior(S_FIELDS)],
                S_FIELDS * lay.cols,
                parallel,
                |y, row| {
                    ctx.run(y, row);
                },
            );
        }
        for c in 0..2 {
            let (own, other) = split_colours(&mut sys, c);
            let ctx = SystemRow {
                lay,
                c,
                consts: &consts[c],
                initial: &initial,
                inc: &inc[c],
                other_sys: other,
                params,
            };
            for_each_row(
                &mut own[interior(S_FIELDS)],
                S_FIELDS * lay.cols,
                parallel,
                |y, row| {
                    ctx.run(y, row);
                },
            );
        }
        if parallel {
            // Whole half-sweeps, each colour's rows split over the threads.
            for _ in 0..params.sor_iterations {
                for c in 0..2 {
                    let (own, other) = split_colours(&mut inc, c);
                    let ctx = SorRow {
                        lay,
                        c,
                        other,
                        sys_own: &sys[c],
                        sys_other: &sys[1 - c],
                        omega: params.omega,
                    };
                    for_each_row(
                        &mut own[interior(F_FIELDS)],
                        F_FIELDS * lay.cols,
                        true,
                        |y, row| {
                            ctx.run(y, row);
                        },
                    );
                }
            }
        } else {
            sor_wavefront(&mut inc, &sys, lay, params);
        }
    }
    for_each_row(flow, w, parallel, |y, row| {
        let (initial, inc) = (&initial, &inc);
        let field = |increment: bool, c: usize, f: usize| {
            let planes = if increment { inc } else { initial };
            lay.field(&planes[c], F_FIELDS, y + 1, f)
        };
        let (u0, v0, u1, v1) = (
            field(false, 0, F_U),
            field(false, 0, F_V),
            field(false, 1, F_U),
            field(false, 1, F_V),
        );
        let (du0, dv0, du1, dv1) = (
            field(true, 0, F_U),
            field(true, 0, F_V),
            field(true, 1, F_U),
            field(true, 1, F_V),
        );
        for (x, out) in row.iter_mut().enumerate() {
            let a = x / 2 + 1;
            *out = if (x + y) & 1 == 0 {
                [u0[a] + du0[a], v0[a] + dv0[a]]
            } else {
                [u1[a] + du1[a], v1[a] + dv1[a]]
            };
        }
    });
}

/// All SOR iterations in one pass over the rows, for the single-threaded path: in step
/// `t`, iteration `i` updates red row `t - 2i`, then black row `t - 2i - 1`. Every row
/// then sees exactly the neighbour values it sees in whole half-sweeps (red rows of an
/// iteration read the black rows of the previous one, black rows the red rows of their
/// own), so the result is bit-identical, with the data of a few rows kept in cache.
fn sor_wavefront(
    inc: &mut [Vec<f32>; 2],
    sys: &[Vec<f32>; 2],
    lay: RbLayout,
    params: &VariationalParams,
) {
    let (h, n) = (lay.h as isize, params.sor_iterations as isize);
    let block = F_FIELDS * lay.cols;
    let mut update = |c: usize, y: isize| {
        if (0..h).contains(&y) {
            let y = y as usize;
            let (own, other) = split_colours(inc, c);
            let ctx = SorRow {
                lay,
                c,
                other,
                sys_own: &sys[c],
                sys_other: &sys[1 - c],
                omega: params.omega,
            };
            ctx.run(y, &mut own[(y + 1) * block..(y + 2) * block]);
        }
    };
    for t in 0..h + 2 * n {
        for i in 0..n {
            let red = t - 2 * i;
            update(0, red);
            update(1, red - 1);
        }
    }
}

/// Colour `c`'s plane mutably and the other colour's plane.
fn split_colours(planes: &mut [Vec<f32>; 2], c: usize) -> (&mut Vec<f32>, &Vec<f32>) {
    let (red, black) = planes.split_at_mut(1);
    if c == 0 {
        (&mut red[0], &black[0])
    } else {
        (&mut black[0], &red[0])
    }
}

/// Smoothness weights α/2 / Ψ'(|∇u|² + |∇v|²) of one colour row, from forward
/// differences of the current flow (zero across the right and bottom borders).
struct WeightRow<'a> {
    lay: RbLayout,
    c: usize,
    initial: &'a [Vec<f32>; 2],
    inc: &'a [Vec<f32>; 2],
    alpha2: f32,
    eps2: f32,
}

impl WeightRow<'_> {
    fn run(&self, y: usize, row: &mut [f32]) {
        let (lay, c) = (self.lay, self.c);
        let (len, x0) = (lay.len(y, c), RbLayout::first_x(y, c));
        let o = 1 - c;
        let (initial, inc) = (self.initial, self.inc);
        let get = |increment: bool, colour: usize, rb_row: usize, f: usize, at: usize| {
            let planes = if increment { inc } else { initial };
            &lay.field(&planes[colour], F_FIELDS, rb_row, f)[at..at + len]
        };
        // Own pixels, right neighbours (same row, other colour), lower neighbours.
        let (wu, wv) = (get(false, c, y + 1, F_U, 1), get(false, c, y + 1, F_V, 1));
        let (du, dv) = (get(true, c, y + 1, F_U, 1), get(true, c, y + 1, F_V, 1));
        let (wur, wvr) = (
            get(false, o, y + 1, F_U, x0 + 1),
            get(false, o, y + 1, F_V, x0 + 1),
        );
        let (dur, dvr) = (
            get(true, o, y + 1, F_U, x0 + 1),
            get(true, o, y + 1, F_V, x0 + 1),
        );
        let (wud, wvd) = (get(false, o, y + 2, F_U, 1), get(false, o, y + 2, F_V, 1));
        let (dud, dvd) = (get(true, o, y + 2, F_U, 1), get(true, o, y + 2, F_V, 1));
        let has_down = if y + 1 < lay.h { 1.0 } else { 0.0 };
        let cols = lay.cols;
        let (wr_all, rest) = row[S_WR * cols..].split_at_mut(cols);
        let wr = &mut wr_all[1..1 + len];
        let wd = &mut rest[1..1 + len];
        for k in 0..len {
            let (cu, cv) = (wu[k] + du[k], wv[k] + dv[k]);
            let ux = (wur[k] + dur[k]) - cu;
            let vx = (wvr[k] + dvr[k]) - cv;
            let uy = has_down * ((wud[k] + dud[k]) - cu);
            let vy = has_down * ((wvd[k] + dvd[k]) - cv);
            let weight = self.alpha2 / (ux * ux + vx * vx + uy * uy + vy * vy + self.eps2).sqrt();
            wr[k] = weight;
            wd[k] = has_down * weight;
        }
        // The last pixel of the row may be on the right border: no edge to the right.
        if len > 0 && x0 + 2 * (len - 1) == lay.w - 1 {
            let k = len - 1;
            let (cu, cv) = (wu[k] + du[k], wv[k] + dv[k]);
            let uy = has_down * ((wud[k] + dud[k]) - cu);
            let vy = has_down * ((wvd[k] + dvd[k]) - cv);
            let weight = self.alpha2 / (uy * uy + vy * vy + self.eps2).sqrt();
            wr[k] = 0.0;
            wd[k] = has_down * weight;
        }
    }
}

/// The linear system of one colour row: data and gradient terms linearised at the
/// current increment, plus the smoothness edges around each pixel acting on the
/// initial flow.
struct SystemRow<'a> {
    lay: RbLayout,
    c: usize,
    consts: &'a [f32],
    initial: &'a [Vec<f32>; 2],
    inc: &'a [f32],
    other_sys: &'a [f32],
    params: &'a VariationalParams,
}

impl SystemRow<'_> {
    fn run(&self, y: usize, row: &mut [f32]) {
        let (lay, c, cols) = (self.lay, self.c, self.lay.cols);
        let (len, x0) = (lay.len(y, c), RbLayout::first_x(y, c));
        let o = 1 - c;
        let zeta2 = self.params.zeta * self.params.zeta;
        let eps2 = self.params.epsilon * self.params.epsilon;
        let delta2 = self.params.delta / 2.0;
        let gamma2 = self.params.gamma / 2.0;
        let k_of = |f: usize| &lay.field(self.consts, C_FIELDS, y + 1, f)[1..1 + len];
        let (ix, iy, iz, inv_norm) = (k_of(C_IX), k_of(C_IY), k_of(C_IZ), k_of(C_INV_NORM));
        let (ixx, ixy, iyy) = (k_of(C_IXX), k_of(C_IXY), k_of(C_IYY));
        let (ixz, iyz, inv_n1, inv_n2) = (k_of(C_IXZ), k_of(C_IYZ), k_of(C_INV_N1), k_of(C_INV_N2));
        let du = &lay.field(self.inc, F_FIELDS, y + 1, F_U)[1..1 + len];
        let dv = &lay.field(self.inc, F_FIELDS, y + 1, F_V)[1..1 + len];
        let flow = |colour: usize, rb_row: usize, f: usize, at: usize| {
            &lay.field(&self.initial[colour], F_FIELDS, rb_row, f)[at..at + len]
        };
        let (wu, wv) = (flow(c, y + 1, F_U, 1), flow(c, y + 1, F_V, 1));
        let (wul, wvl) = (flow(o, y + 1, F_U, x0), flow(o, y + 1, F_V, x0));
        let (wur, wvr) = (flow(o, y + 1, F_U, x0 + 1), flow(o, y + 1, F_V, x0 + 1));
        let (wuu, wvu) = (flow(o, y, F_U, 1), flow(o, y, F_V, 1));
        let (wudn, wvdn) = (flow(o, y + 2, F_U, 1), flow(o, y + 2, F_V, 1));
        let wl = &lay.field(self.other_sys, S_FIELDS, y + 1, S_WR)[x0..x0 + len];
        let wup = &lay.field(self.other_sys, S_FIELDS, y, S_WD)[1..1 + len];
        let (head, weights) = row.split_at_mut(S_WR * cols);
        let wr = &weights[1..1 + len];
        let wd = &weights[cols + 1..cols + 1 + len];
        let (inv_a11, rest) = head.split_at_mut(cols);
        let (a12, rest) = rest.split_at_mut(cols);
        let (inv_a22, rest) = rest.split_at_mut(cols);
        let (b1, b2) = rest.split_at_mut(cols);
        let (inv_a11, a12, inv_a22) = (
            &mut inv_a11[1..1 + len],
            &mut a12[1..1 + len],
            &mut inv_a22[1..1 + len],
        );
        let (b1, b2) = (&mut b1[1..1 + len], &mut b2[1..1 + len]);
        for k in 0..len {
            let (u, v) = (du[k], dv[k]);
            // Colour constancy, normalised by |∇I|² + ζ².
            let r = iz[k] + ix[k] * u + iy[k] * v;
            let wc = delta2 / (r * r * inv_norm[k] + eps2).sqrt() * inv_norm[k];
            let mut s11 = wc * (ix[k] * ix[k]) + zeta2;
            let mut s12 = wc * (ix[k] * iy[k]);
            let mut s22 = wc * (iy[k] * iy[k]) + zeta2;
            let mut t1 = -wc * (iz[k] * ix[k]);
            let mut t2 = -wc * (iz[k] * iy[k]);
            // Gradient constancy, each component normalised by its own gradient.
            let rx = ixz[k] + ixx[k] * u + ixy[k] * v;
            let ry = iyz[k] + ixy[k] * u + iyy[k] * v;
            let wg = gamma2 / (rx * rx * inv_n1[k] + ry * ry * inv_n2[k] + eps2).sqrt();
            let (g1, g2) = (wg * inv_n1[k], wg * inv_n2[k]);
            s11 += g1 * (ixx[k] * ixx[k]) + g2 * (ixy[k] * ixy[k]);
            s12 += g1 * (ixx[k] * ixy[k]) + g2 * (ixy[k] * iyy[k]);
            s22 += g1 * (ixy[k] * ixy[k]) + g2 * (iyy[k] * iyy[k]);
            t1 -= g1 * (ixx[k] * ixz[k]) + g2 * (ixy[k] * iyz[k]);
            t2 -= g1 * (ixy[k] * ixz[k]) + g2 * (iyy[k] * iyz[k]);
            // Smoothness edges right, left, down, up (weight 0 where there is none).
            let sum_w = wr[k] + wl[k] + wd[k] + wup[k];
            let (pu, pv) = (wu[k], wv[k]);
            let eu = wr[k] * (wur[k] - pu) - wl[k] * (pu - wul[k]) + wd[k] * (wudn[k] - pu)
                - wup[k] * (pu - wuu[k]);
            let ev = wr[k] * (wvr[k] - pv) - wl[k] * (pv - wvl[k]) + wd[k] * (wvdn[k] - pv)
                - wup[k] * (pv - wvu[k]);
            inv_a11[k] = 1.0 / (s11 + sum_w);
            a12[k] = s12;
            inv_a22[k] = 1.0 / (s22 + sum_w);
            b1[k] = t1 + eu;
            b2[k] = t2 + ev;
        }
    }
}

/// One SOR update of the increments of one colour row from those of the other colour.
struct SorRow<'a> {
    lay: RbLayout,
    c: usize,
    other: &'a [f32],
    sys_own: &'a [f32],
    sys_other: &'a [f32],
    omega: f32,
}

impl SorRow<'_> {
    fn run(&self, y: usize, row: &mut [f32]) {
        let (lay, cols) = (self.lay, self.lay.cols);
        let (len, x0) = (lay.len(y, self.c), RbLayout::first_x(y, self.c));
        let own = |f: usize| &lay.field(self.sys_own, S_FIELDS, y + 1, f)[1..1 + len];
        let (inv_a11, a12, inv_a22, b1, b2) = (
            own(S_INV_A11),
            own(S_A12),
            own(S_INV_A22),
            own(S_B1),
            own(S_B2),
        );
        let (wr, wd) = (own(S_WR), own(S_WD));
        let wl = &lay.field(self.sys_other, S_FIELDS, y + 1, S_WR)[x0..x0 + len];
        let wup = &lay.field(self.sys_other, S_FIELDS, y, S_WD)[1..1 + len];
        let inc = |rb_row: usize, f: usize, at: usize| {
            &lay.field(self.other, F_FIELDS, rb_row, f)[at..at + len]
        };
        let (ul, vl) = (inc(y + 1, F_U, x0), inc(y + 1, F_V, x0));
        let (ur, vr) = (inc(y + 1, F_U, x0 + 1), inc(y + 1, F_V, x0 + 1));
        let (uu, vu) = (inc(y, F_U, 1), inc(y, F_V, 1));
        let (ud, vd) = (inc(y + 2, F_U, 1), inc(y + 2, F_V, 1));
        let (du, dv) = row.split_at_mut(cols);
        let (du, dv) = (&mut du[1..1 + len], &mut dv[1..1 + len]);
        let omega = self.omega;
        for k in 0..len {
            let sig_u = wl[k] * ul[k] + wr[k] * ur[k] + wup[k] * uu[k] + wd[k] * ud[k];
            let sig_v = wl[k] * vl[k] + wr[k] * vr[k] + wup[k] * vu[k] + wd[k] * vd[k];
            let u = du[k] + omega * ((sig_u + b1[k] - dv[k] * a12[k]) * inv_a11[k] - du[k]);
            du[k] = u;
            dv[k] += omega * ((sig_v + b2[k] - u * a12[k]) * inv_a22[k] - dv[k]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::gray::to_gray;
    use crate::flow::test_scenes::{Motion, Scene};

    #[test]
    fn layout_indexes_every_pixel_once_and_finds_neighbours() {
        // Proves the red-black layout is a bijection of the pixels (odd width, both
        // colours) and that the neighbour columns the row kernels use are right: the
        // left / right neighbour of colour column k + 1 is column k + x0 / k + x0 + 1 of
        // the other colour, and up / down are column k + 1.
        let (w, h) = (5, 4);
        let lay = RbLayout::new(w, h);
        let mut seen = [vec![0u8; (h + 2) * lay.cols], vec![0u8; (h + 2) * lay.cols]];
        for y in 0..h {
            for (c, seen_c) in seen.iter_mut().enumerate() {
                let x0 = RbLayout::first_x(y, c);
                for k in 0..lay.len(y, c) {
                    let x = x0 + 2 * k;
                    assert!(x < w && (x + y) % 2 == c);
                    let at = lay.index(1, 0, x, y);
                    assert_eq!(at, (y + 1) * lay.cols + k + 1);
                    seen_c[at] += 1;
                    if x > 0 {
                        assert_eq!(lay.index(1, 0, x - 1, y), (y + 1) * lay.cols + k + x0);
                    }
                    if x + 1 < w {
                        assert_eq!(lay.index(1, 0, x + 1, y), (y + 1) * lay.cols + k + x0 + 1);
                    }
                    if y + 1 < h {
                        assert_eq!(lay.index(1, 0, x, y + 1), (y + 2) * lay.cols + k + 1);
                    }
                }
            }
        }
        let total: usize = seen.iter().flatten().map(|&v| usize::from(v)).sum();
        assert_eq!(total, w * h);
        assert!(seen.iter().flatten().all(|&v| v <= 1));
    }

    #[test]
    fn refinement_improves_a_perturbed_flow() {
        // Proves the refinement pulls a flow that is 0.6 px off (uniformly) towards the
        // true sub-pixel translation of a textured scene. OpenCV's formulation moves
        // about a third of the way per call (its data terms use doubled derivatives and
        // one warp); measured 0.60 -> 0.42 px, bound 0.48 px. A sign or index error in
        // the system or the SOR makes the error grow instead.
        let scene = Scene::new(64, 48, 5, Motion::Translation { du: 1.3, dv: -0.7 });
        let g0 = to_gray(&scene.frame0);
        let g1 = to_gray(&scene.frame1);
        let mut flow = FlowField::filled(64, 48, [1.3 + 0.6, -0.7]);
        let before = scene.epe(&flow);
        let params = VariationalParams {
            fixed_point_iterations: 10,
            sor_iterations: 10,
            ..VariationalParams::default()
        };
        refine_flow(&g0, &g1, &mut flow, &params).unwrap();
        let after = scene.epe(&flow);
        assert!(after < 0.8 * before, "{before} -> {after}");
        // The correction is towards the truth on average (u decreases, v stays).
        let mean_u = flow.data.iter().map(|f| f[0]).sum::<f32>() / flow.len() as f32;
        assert!(mean_u < 1.3 + 0.5, "{mean_u}");
    }

    #[test]
    fn zero_iterations_leave_the_flow_unchanged() {
        // Proves fixed_point_iterations = 0 is the identity (the ultrafast preset).
        let scene = Scene::new(32, 24, 1, Motion::Translation { du: 1.0, dv: 0.0 });
        let (g0, g1) = (to_gray(&scene.frame0), to_gray(&scene.frame1));
        let mut flow = FlowField::filled(32, 24, [0.25, 0.5]);
        let params = VariationalParams {
            fixed_point_iterations: 0,
            ..VariationalParams::default()
        };
        refine_flow(&g0, &g1, &mut flow, &params).unwrap();
        assert!(flow.data.iter().all(|f| *f == [0.25, 0.5]));
    }

    #[test]
    fn tiny_images_do_not_panic() {
        // Proves the red-black borders work down to 1x1 and 2x1 images: the flow stays
        // finite (a flat image gives no data term, so the flow stays as it was).
        for (w, h) in [(1, 1), (2, 1), (1, 3), (3, 2)] {
            let g = Plane::filled(w, h, 100u8);
            let mut flow = FlowField::filled(w, h, [0.5, -0.5]);
            refine_flow(&g, &g, &mut flow, &VariationalParams::default()).unwrap();
            for f in &flow.data {
                assert!(
                    (f[0] - 0.5).abs() < 1e-3 && (f[1] + 0.5).abs() < 1e-3,
                    "{f:?}"
                );
            }
        }
    }

    #[test]
    fn bad_inputs_are_errors() {
        // Proves size mismatches and invalid parameters are reported, not panics.
        let g = Plane::filled(8, 8, 0u8);
        let mut small = FlowField::filled(4, 8, [0.0, 0.0]);
        let p = VariationalParams::default();
        assert!(matches!(
            refine_flow(&g, &g, &mut small, &p),
            Err(FlowError::SizeMismatch { .. })
        ));
        let mut f = FlowField::filled(8, 8, [0.0, 0.0]);
        for bad in [
            VariationalParams { omega: 2.0, ..p },
            VariationalParams {
                alpha: f32::NAN,
                ..p
            },
            VariationalParams { epsilon: 0.0, ..p },
        ] {
            assert!(matches!(
                refine_flow(&g, &g, &mut f, &bad),
                Err(FlowError::BadParameter { .. })
            ));
        }
    }
}
