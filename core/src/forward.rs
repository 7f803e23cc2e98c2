//! The forward pass, written once for every precision ([`Numerics`]).
//!
//! Every layer works on token rows in the arena regions of the
//! [`MemoryPlan`]: attention one 7x7 window at a time (shifted windows by index
//! remapping and the region mask, never by rolling a tensor), MLPs, merges,
//! expands and heads a tile of [`TILE_ROWS`] tokens at a time, in place where
//! the data flow allows.

use crate::config::{
    ModelConfig, BLOCKS_PER_STAGE, GRID, HEADS, IMAGE_SIZE, MLP_RATIO, PATCH_SIZE, SHIFT, STAGES,
    WINDOW, WINDOW_TOKENS,
};
use crate::kernels::Kernels;
use crate::maps::{MapElem, MapScales};
use crate::network::{Block, Expand, Linear, Matrix, Merge, Network, Norm};
use crate::numerics::Numerics;
use crate::plan::{MemoryPlan, Region, TILE_ROWS};
use crate::points::{BlockSite, Observer, Phase, Point, Stage};

/// Per-point activation scales (all 1 for the float precisions).
#[derive(Clone, Copy)]
pub(crate) struct Scales<'s>(pub &'s [f32]);

impl Scales<'_> {
    #[inline]
    fn scale(&self, p: Point) -> f32 {
        self.0.get(p.index()).copied().unwrap_or(1.0)
    }
    #[inline]
    fn inv(&self, p: Point) -> f32 {
        1.0 / self.scale(p)
    }

    /// Scales of the output planes: quality in i16 units, angle over +-pi/2, width as calibrated.
    pub(crate) fn maps(&self) -> MapScales {
        MapScales {
            quality: self.scale(Point::Head(0)) * 127.0 / 32767.0,
            angle: core::f32::consts::FRAC_PI_2 / 127.0,
            width: self.scale(Point::Head(3)),
        }
    }
}

/// What every layer needs besides its weights and buffers.
pub(crate) struct Ctx<'c, O> {
    pub kernels: &'c Kernels,
    pub scales: Scales<'c>,
    pub eps: f32,
    pub obs: &'c mut O,
}

/// Splits `arena` into the given regions, which must be disjoint (in any order).
pub(crate) fn carve<'b, const K: usize>(
    mut arena: &'b mut [u8],
    regions: [Region; K],
) -> [&'b mut [u8]; K] {
    let mut order: [usize; K] = core::array::from_fn(|i| i);
    order.sort_unstable_by_key(|&i| regions[i].offset);
    let mut out: [&'b mut [u8]; K] = core::array::from_fn(|_| Default::default());
    let mut consumed = 0;
    for i in order {
        let region = regions[i];
        let rest = core::mem::take(&mut arena);
        let (_, rest) = rest.split_at_mut(region.offset - consumed);
        let (mine, rest) = rest.split_at_mut(region.len);
        out[i] = mine;
        arena = rest;
        consumed = region.end();
    }
    out
}

/// A region's bytes as elements (regions are aligned and sized for their type).
pub(crate) fn typed<T: bytemuck::Pod>(bytes: &mut [u8]) -> &mut [T] {
    bytemuck::cast_slice_mut(bytes)
}

struct LayerBufs<'b, N: Numerics> {
    row: &'b mut [f32],
    window_in: &'b mut [N::KernelIn],
    window_out: &'b mut [N::KernelIn],
    qkv: &'b mut [f32],
    scores: &'b mut [f32],
    tile_in: &'b mut [N::KernelIn],
    tile_out: &'b mut [f32],
}

/// LayerNorm of `x` in place (biased variance, as PyTorch).
fn layer_norm(x: &mut [f32], norm: &Norm<'_>, eps: f32) {
    let n = x.len() as f32;
    let mean = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    let inv = 1.0 / libm::sqrtf(var + eps);
    for ((v, g), b) in x.iter_mut().zip(norm.gain).zip(norm.bias) {
        *v = (*v - mean) * inv * g + b;
    }
}

fn load_row<N: Numerics>(src: &[N::Act], scale: f32, dst: &mut [f32]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = N::load(*s, scale);
    }
}

fn store_row<N: Numerics>(src: &[f32], inv_scale: f32, dst: &mut [N::Act]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = N::store(*s, inv_scale);
    }
}

/// Converts a row to kernel input at a fixed (calibrated) scale.
fn kernel_row<N: Numerics>(src: &[f32], inv_scale: f32, dst: &mut [N::KernelIn]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = N::to_kernel(*s, inv_scale);
    }
}

/// Converts a row to kernel input at its own scale ([`Numerics::row_scale`]), returned.
fn kernel_row_scaled<N: Numerics>(src: &[f32], dst: &mut [N::KernelIn]) -> f32 {
    let scale = N::row_scale(src);
    kernel_row::<N>(src, 1.0 / scale, dst);
    scale
}

fn acts_to_kernel<N: Numerics>(src: &[N::Act], dst: &mut [N::KernelIn]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = N::act_to_kernel(*s);
    }
}

fn add_bias(rows: &mut [f32], bias: &[f32]) {
    for row in rows.chunks_exact_mut(bias.len()) {
        for (v, b) in row.iter_mut().zip(bias) {
            *v += b;
        }
    }
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Which of the three shift bands (`[0, side-7)`, `[side-7, side-3)`, `[side-3, side)`)
/// a rolled coordinate falls in: the standard Swin region mask.
fn band(p: usize, side: usize) -> u8 {
    if p < side - WINDOW {
        0
    } else if p < side - SHIFT {
        1
    } else {
        2
    }
}

/// Logit added to a masked pair, as the reference's `attn_mask`.
const MASKED: f32 = -100.0;

#[allow(clippy::too_many_arguments)]
fn swin_block<N: Numerics, O: Observer>(
    ctx: &mut Ctx<'_, O>,
    blk: &Block<'_, N::Weight>,
    stage: Stage,
    block: u8,
    x: &mut [N::Act],
    x_point: Point,
    side: usize,
    dim: usize,
    heads: usize,
    bufs: &mut LayerBufs<'_, N>,
) -> Point {
    let pt = |site| Point::Block { stage, block, site };
    let s_in = ctx.scales.scale(x_point);
        let s_att = ctx.scales.scale(pt(BlockSite::Attention));
    let att_scales = [s_att; WINDOW_TOKENS];
    let inv_res = ctx.scales.inv(pt(BlockSite::Residual));
    let shifted = block % 2 == 1 && side > WINDOW;
    let hd = dim / heads;
    let q_scale = 1.0 / libm::sqrtf(hd as f32);
    let windows = side / WINDOW;
    let n = WINDOW_TOKENS;

    for wr in 0..windows {
        for wc in 0..windows {
            let mut token = [0usize; WINDOW_TOKENS];
            let mut region = [0u8; WINDOW_TOKENS];
            for i in 0..WINDOW {
                for j in 0..WINDOW {
                    let (r, c) = (wr * WINDOW + i, wc * WINDOW + j);
                    let t = i * WINDOW + j;
                    if shifted {
                        token[t] = ((r + SHIFT) % side) * side + (c + SHIFT) % side;
                        region[t] = band(r, side) * 3 + band(c, side);
                    } else {
                        token[t] = r * side + c;
                    }
                }
            }
            let row = &mut bufs.row[..dim];
            let mut in_scales = [0.0f32; WINDOW_TOKENS];
            for t in 0..n {
                load_row::<N>(&x[token[t] * dim..][..dim], s_in, row);
                layer_norm(row, &blk.norm1, ctx.eps);
                ctx.obs.observe(pt(BlockSite::Norm1), token[t], row);
                in_scales[t] = kernel_row_scaled::<N>(row, &mut bufs.window_in[t * dim..][..dim]);
            }
            let inv_att = 1.0 / s_att;
            for h in 0..heads {
                let (q, rest) = bufs.qkv.split_at_mut(n * hd);
                let (k, v) = rest.split_at_mut(n * hd);
                for (part, buf) in [(0, &mut *q), (1, &mut *k), (2, &mut *v)] {
                    let lo = part * dim + h * hd;
                    let w = blk.qkv.weight.row_block(lo, lo + hd);
                    N::gemm(
                        ctx.kernels,
                        &bufs.window_in[..n * dim],
                        &in_scales,
                        n,
                        &w,
                        &mut buf[..n * hd],
                        false,
                    );
                    add_bias(&mut buf[..n * hd], &blk.qkv.bias[lo..lo + hd]);
                }
                for qv in q[..n * hd].iter_mut() {
                    *qv *= q_scale;
                }
                for t1 in 0..n {
                    let (i1, j1) = (t1 / WINDOW, t1 % WINDOW);
                    let qrow = &q[t1 * hd..][..hd];
                    let logits = &mut bufs.scores[t1 * n..][..n];
                    let mut max = f32::NEG_INFINITY;
                    for t2 in 0..n {
                        let (i2, j2) = (t2 / WINDOW, t2 % WINDOW);
                        let rel =
                            (i1 + WINDOW - 1 - i2) * (2 * WINDOW - 1) + (j1 + WINDOW - 1 - j2);
                        let mut logit =
                            dot(qrow, &k[t2 * hd..][..hd]) + blk.relative_bias[rel * heads + h];
                        if region[t1] != region[t2] {
                            logit += MASKED;
                        }
                        logits[t2] = logit;
                        max = max.max(logit);
                    }
                    let mut sum = 0.0;
                    for l in logits.iter_mut() {
                        *l = libm::expf(*l - max);
                        sum += *l;
                    }
                    let out = &mut bufs.row[..hd];
                    out.fill(0.0);
                    for (t2, p) in logits.iter().enumerate() {
                        let p = p / sum;
                        for (o, vv) in out.iter_mut().zip(&v[t2 * hd..][..hd]) {
                            *o += p * vv;
                        }
                    }
                    kernel_row::<N>(
                        out,
                        inv_att,
                        &mut bufs.window_out[t1 * dim + h * hd..][..hd],
                    );
                }
            }
            for t in 0..n {
                let row = &mut bufs.row[..dim];
                for (r, k) in row.iter_mut().zip(&bufs.window_out[t * dim..][..dim]) {
                    *r = N::from_kernel(*k, s_att);
                }
                ctx.obs.observe(pt(BlockSite::Attention), token[t], row);
            }
            let mut start = 0;
            while start < n {
                let m = TILE_ROWS.min(n - start);
                let out = &mut bufs.tile_out[..m * dim];
                N::gemm(
                    ctx.kernels,
                    &bufs.window_out[start * dim..(start + m) * dim],
                    &att_scales[..m],
                    m,
                    &blk.proj.weight,
                    out,
                    false,
                );
                for r in 0..m {
                    let t = token[start + r];
                    let xt = &mut x[t * dim..][..dim];
                    let row = &mut bufs.row[..dim];
                    for c in 0..dim {
                        row[c] = out[r * dim + c] + blk.proj.bias[c] + N::load(xt[c], s_in);
                    }
                    ctx.obs.observe(pt(BlockSite::Residual), t, row);
                    store_row::<N>(row, inv_res, xt);
                }
                start += m;
            }
        }
    }

    let s_res = ctx.scales.scale(pt(BlockSite::Residual));
    let inv_out = ctx.scales.inv(pt(BlockSite::Output));
    let hidden = MLP_RATIO * dim;
    let tokens = side * side;
    let mut start = 0;
    while start < tokens {
                let m = TILE_ROWS.min(tokens - start);
        let mut row_scales = [0.0f32; TILE_ROWS];
        for r in 0..m {
            let row = &mut bufs.row[..dim];
            load_row::<N>(&x[(start + r) * dim..][..dim], s_res, row);
            layer_norm(row, &blk.norm2, ctx.eps);
            ctx.obs.observe(pt(BlockSite::Norm2), start + r, row);
            row_scales[r] = kernel_row_scaled::<N>(row, &mut bufs.tile_in[r * dim..][..dim]);
        }
        let h = &mut bufs.tile_out[..m * hidden];
        N::gemm(
            ctx.kernels,
            &bufs.tile_in[..m * dim],
            &row_scales[..m],
            m,
            &blk.fc1.weight,
            h,
            false,
        );
        for r in 0..m {
            let hr = &mut h[r * hidden..][..hidden];
            for (v, b) in hr.iter_mut().zip(blk.fc1.bias) {
                *v = (*v + b).max(0.0);
            }
            ctx.obs.observe(pt(BlockSite::Hidden), start + r, hr);
            row_scales[r] = kernel_row_scaled::<N>(hr, &mut bufs.tile_in[r * hidden..][..hidden]);
        }
        let out = &mut bufs.tile_out[..m * dim];
        N::gemm(
            ctx.kernels,
            &bufs.tile_in[..m * hidden],
            &row_scales[..m],
            m,
            &blk.fc2.weight,
            out,
            false,
        );
        for r in 0..m {
            let xt = &mut x[(start + r) * dim..][..dim];
            let row = &mut bufs.row[..dim];
            for c in 0..dim {
                row[c] = out[r * dim + c] + blk.fc2.bias[c] + N::load(xt[c], s_res);
            }
            ctx.obs.observe(pt(BlockSite::Output), start + r, row);
            store_row::<N>(row, inv_out, xt);
        }
        start += m;
    }
    pt(BlockSite::Output)
}

/// Patch merging of encoder stage `s`: `x` (side, dim) into `dst` (side/2, 2 dim).
#[allow(clippy::too_many_arguments)]
fn merge<N: Numerics, O: Observer>(
    ctx: &mut Ctx<'_, O>,
    mg: &Merge<'_, N::Weight>,
    s: u8,
    x: &[N::Act],
    x_point: Point,
    side: usize,
    dim: usize,
    dst: &mut [N::Act],
    bufs: &mut LayerBufs<'_, N>,
) -> Point {
        let s_x = ctx.scales.scale(x_point);
    let inv_down = ctx.scales.inv(Point::Downsample(s));
    let out_side = side / 2;
    let tokens = out_side * out_side;
    let (k, n) = (4 * dim, 2 * dim);
    let mut start = 0;
    while start < tokens {
        let m = TILE_ROWS.min(tokens - start);
        let mut row_scales = [0.0f32; TILE_ROWS];
        for r in 0..m {
            let o = start + r;
            let (orow, ocol) = (o / out_side, o % out_side);
            let row = &mut bufs.row[..k];
            // x0 = (0,0), x1 = (1,0), x2 = (0,1), x3 = (1,1) in (row, col) order.
            for (q, (dr, dc)) in [(0, 0), (1, 0), (0, 1), (1, 1)].into_iter().enumerate() {
                let src = (2 * orow + dr) * side + 2 * ocol + dc;
                load_row::<N>(&x[src * dim..][..dim], s_x, &mut row[q * dim..][..dim]);
            }
            layer_norm(row, &mg.norm, ctx.eps);
            ctx.obs.observe(Point::MergeNorm(s), o, row);
            row_scales[r] = kernel_row_scaled::<N>(row, &mut bufs.tile_in[r * k..][..k]);
        }
        let out = &mut bufs.tile_out[..m * n];
        N::gemm(
            ctx.kernels,
            &bufs.tile_in[..m * k],
            &row_scales[..m],
            m,
            &mg.reduction,
            out,
            false,
        );
        for r in 0..m {
            let o = start + r;
            ctx.obs.observe(Point::Downsample(s), o, &out[r * n..][..n]);
            store_row::<N>(&out[r * n..][..n], inv_down, &mut dst[o * n..][..n]);
        }
        start += m;
    }
    Point::Downsample(s)
}

/// Patch expand of decoder step `i`, in place: `tokens` of `dim` become `4 tokens` of `dim/2`.
fn expand<N: Numerics, O: Observer>(
    ctx: &mut Ctx<'_, O>,
    ex: &Expand<'_, N::Weight>,
    i: u8,
    x: &mut [N::Act],
    x_point: Point,
    tokens: usize,
    dim: usize,
    bufs: &mut LayerBufs<'_, N>,
) -> Point {
    let s_x = ctx.scales.scale(x_point);
    let inv_out = ctx.scales.inv(Point::Expand(i));
    let (n, half) = (2 * dim, dim / 2);
    // Backwards: the outputs of tokens [start, end) land at or after element
    // 2 * start * dim, beyond the inputs [0, start * dim) still to be read.
    let mut end = tokens;
    while end > 0 {
        let start = end.saturating_sub(TILE_ROWS);
        let m = end - start;
        acts_to_kernel::<N>(&x[start * dim..end * dim], &mut bufs.tile_in[..m * dim]);
        let out = &mut bufs.tile_out[..m * n];
        N::gemm(
            ctx.kernels,
            &bufs.tile_in[..m * dim],
            &[s_x; TILE_ROWS][..m],
            m,
            &ex.expand,
            out,
            false,
        );
        for r in 0..m {
            for q in 0..4 {
                let o = 4 * (start + r) + q;
                let row = &mut bufs.row[..half];
                row.copy_from_slice(&out[r * n + q * half..][..half]);
                layer_norm(row, &ex.norm, ctx.eps);
                ctx.obs.observe(Point::Expand(i), o, row);
                store_row::<N>(row, inv_out, &mut x[o * half..][..half]);
            }
        }
        end = start;
    }
    Point::Expand(i)
}

/// Skip-concat linear of decoder step `i`, in place on `x`.
#[allow(clippy::too_many_arguments)]
fn concat<N: Numerics, O: Observer>(
    ctx: &mut Ctx<'_, O>,
    lin: &Linear<'_, N::Weight>,
    i: u8,
    x: &mut [N::Act],
    x_point: Point,
    skip: &[N::Act],
    skip_point: Point,
    tokens: usize,
    dim: usize,
    bufs: &mut LayerBufs<'_, N>,
) -> Point {
    let (s_x, s_skip) = (ctx.scales.scale(x_point), ctx.scales.scale(skip_point));
    let inv_out = ctx.scales.inv(Point::ConcatLinear(i));
    let (w_x, w_skip): (Matrix<'_, _>, Matrix<'_, _>) = (
        lin.weight.column_block(0, dim),
        lin.weight.column_block(dim, 2 * dim),
    );
    let mut start = 0;
    while start < tokens {
        let m = TILE_ROWS.min(tokens - start);
        let rows = start * dim..(start + m) * dim;
        let out = &mut bufs.tile_out[..m * dim];
        acts_to_kernel::<N>(&x[rows.clone()], &mut bufs.tile_in[..m * dim]);
        N::gemm(
            ctx.kernels,
            &bufs.tile_in[..m * dim],
            &[s_x; TILE_ROWS][..m],
            m,
            &w_x,
            out,
            false,
        );
        acts_to_kernel::<N>(&skip[rows.clone()], &mut bufs.tile_in[..m * dim]);
        N::gemm(
            ctx.kernels,
            &bufs.tile_in[..m * dim],
            &[s_skip; TILE_ROWS][..m],
            m,
            &w_skip,
            out,
            true,
        );
        add_bias(out, lin.bias);
        for r in 0..m {
            ctx.obs
                .observe(Point::ConcatLinear(i), start + r, &out[r * dim..][..dim]);
        }
        store_row::<N>(out, inv_out, &mut x[rows]);
        start += m;
    }
    Point::ConcatLinear(i)
}

/// A LayerNorm over every token of `x`, in place, writing at `point`'s scale.
#[allow(clippy::too_many_arguments)]
fn norm_tokens<N: Numerics, O: Observer>(
    ctx: &mut Ctx<'_, O>,
    norm: &Norm<'_>,
    point: Point,
    x: &mut [N::Act],
    x_point: Point,
    tokens: usize,
    dim: usize,
    row: &mut [f32],
) -> Point {
    let (s_x, inv_out) = (ctx.scales.scale(x_point), ctx.scales.inv(point));
    let row = &mut row[..dim];
    for t in 0..tokens {
        let xt = &mut x[t * dim..][..dim];
        load_row::<N>(xt, s_x, row);
        layer_norm(row, norm, ctx.eps);
        ctx.obs.observe(point, t, row);
        store_row::<N>(row, inv_out, xt);
    }
    point
}

/// Runs the network from the stored input to the output planes.
pub(crate) fn run<N: Numerics, O: Observer>(
    net: &Network<'_, N::Weight>,
    cfg: &ModelConfig,
    plan: &MemoryPlan,
    arena: &mut [u8],
    ctx: &mut Ctx<'_, O>,
) {
    patch_embed::<N, O>(net, cfg, plan, arena, ctx);
    ctx.obs.stage_done(Phase::PatchEmbed);
    let x_point = encoder_decoder::<N, O>(net, cfg, plan, arena, ctx);
    heads::<N, O>(net, cfg, plan, arena, x_point, ctx);
    ctx.obs.stage_done(Phase::Heads);
}

/// The patch embedding: stored input to `skip[0]`.
fn patch_embed<N: Numerics, O: Observer>(
    net: &Network<'_, N::Weight>,
    cfg: &ModelConfig,
    plan: &MemoryPlan,
    arena: &mut [u8],
    ctx: &mut Ctx<'_, O>,
) {
    let l = &plan.layer;
    let [input, s0, row, tile_in, tile_out] = carve(
        arena,
        [plan.input, plan.skips[0], l.row, l.tile_in, l.tile_out],
    );
    let (input, s0): (&[N::Act], &mut [N::Act]) = (typed(input), typed(s0));
    let (row, tile_in, tile_out): (&mut [f32], &mut [N::KernelIn], &mut [f32]) =
        (typed(row), typed(tile_in), typed(tile_out));
    let c = cfg.embed_dim as usize;
    let k = cfg.input_channels() * PATCH_SIZE * PATCH_SIZE;
    let s_in = ctx.scales.scale(Point::Input);
    let inv_out = ctx.scales.inv(Point::PatchEmbed);
    let plane = IMAGE_SIZE * IMAGE_SIZE;
    let tokens = GRID * GRID;
    let mut start = 0;
    while start < tokens {
        let m = TILE_ROWS.min(tokens - start);
        for r in 0..m {
            let (tr, tc) = ((start + r) / GRID, (start + r) % GRID);
            let dst = &mut tile_in[r * k..][..k];
            for ch in 0..cfg.input_channels() {
                for i in 0..PATCH_SIZE {
                    let src = ch * plane + (PATCH_SIZE * tr + i) * IMAGE_SIZE + PATCH_SIZE * tc;
                    let d = (ch * PATCH_SIZE + i) * PATCH_SIZE;
                    acts_to_kernel::<N>(&input[src..src + PATCH_SIZE], &mut dst[d..d + PATCH_SIZE]);
                }
            }
        }
        let out = &mut tile_out[..m * c];
        N::gemm(
            ctx.kernels,
            &tile_in[..m * k],
            &[s_in; TILE_ROWS][..m],
            m,
            &net.patch_embed.weight,
            out,
            false,
        );
        add_bias(out, net.patch_embed.bias);
        for r in 0..m {
            let row = &mut row[..c];
            row.copy_from_slice(&out[r * c..][..c]);
            layer_norm(row, &net.patch_norm, ctx.eps);
            ctx.obs.observe(Point::PatchEmbed, start + r, row);
            store_row::<N>(row, inv_out, &mut s0[(start + r) * c..][..c]);
        }
        start += m;
    }
}

/// Encoder, bottleneck and decoder; returns the point that last wrote `x`.
fn encoder_decoder<N: Numerics, O: Observer>(
    net: &Network<'_, N::Weight>,
    cfg: &ModelConfig,
    plan: &MemoryPlan,
    arena: &mut [u8],
    ctx: &mut Ctx<'_, O>,
) -> Point {
    let l = &plan.layer;
    let [x, s0, s1, s2, s3, row, window_in, window_out, qkv, scores, tile_in, tile_out] = carve(
        arena,
        [
            plan.x,
            plan.skips[0],
            plan.skips[1],
            plan.skips[2],
            plan.skips[3],
            l.row,
            l.window_in,
            l.window_out,
            l.qkv,
            l.scores,
            l.tile_in,
            l.tile_out,
        ],
    );
    let x: &mut [N::Act] = typed(x);
    let skips: [&mut [N::Act]; STAGES] = [typed(s0), typed(s1), typed(s2), typed(s3)];
    let mut bufs = LayerBufs::<N> {
        row: typed(row),
        window_in: typed(window_in),
        window_out: typed(window_out),
        qkv: typed(qkv),
        scores: typed(scores),
        tile_in: typed(tile_in),
        tile_out: typed(tile_out),
    };

    // Encoder: skip[s] is the input of stage s.
    let mut skip_points = [Point::PatchEmbed; STAGES];
    let mut x_point = Point::PatchEmbed;
    for s in 0..STAGES {
        let side = ModelConfig::stage_side(s);
        let (dim, tokens) = (cfg.stage_dim(s), side * side);
        x[..tokens * dim].copy_from_slice(&skips[s][..tokens * dim]);
        x_point = skip_points[s];
        for b in 0..BLOCKS_PER_STAGE {
            let blk = &net.encoder[s][b];
            let stage = Stage::Encoder(s as u8);
            x_point = swin_block::<N, O>(
                ctx, blk, stage, b as u8, x, x_point, side, dim, HEADS[s], &mut bufs,
            );
        }
        if s + 1 < STAGES {
            let mg = &net.merges[s];
            skip_points[s + 1] = merge::<N, O>(
                ctx,
                mg,
                s as u8,
                x,
                x_point,
                side,
                dim,
                skips[s + 1],
                &mut bufs,
            );
        }
        ctx.obs.stage_done(Phase::Encoder(s as u8));
    }
    let deepest = cfg.stage_dim(STAGES - 1);
    x_point = norm_tokens::<N, O>(
        ctx,
        &net.norm,
        Point::BottleneckNorm,
        x,
        x_point,
        WINDOW_TOKENS,
        deepest,
        bufs.row,
    );
    ctx.obs.stage_done(Phase::Bottleneck);

    // Decoder: step 0 expands the bottleneck; steps 1..=3 concat, blocks, expand.
    for i in 0..STAGES {
        let s = STAGES - 1 - i;
        let side = ModelConfig::stage_side(s);
        let (dim, tokens) = (cfg.stage_dim(s), side * side);
        if i > 0 {
            let step = i as u8;
            let lin = &net.concats[i - 1];
            x_point = concat::<N, O>(
                ctx,
                lin,
                step,
                x,
                x_point,
                skips[s],
                skip_points[s],
                tokens,
                dim,
                &mut bufs,
            );
            for b in 0..BLOCKS_PER_STAGE {
                let blk = &net.decoder[i - 1][b];
                let stage = Stage::Decoder(step);
                x_point = swin_block::<N, O>(
                    ctx, blk, stage, b as u8, x, x_point, side, dim, HEADS[s], &mut bufs,
                );
            }
        }
        if i + 1 < STAGES {
            x_point = expand::<N, O>(
                ctx,
                &net.expands[i],
                i as u8,
                x,
                x_point,
                tokens,
                dim,
                &mut bufs,
            );
        }
        ctx.obs.stage_done(Phase::Decoder(i as u8));
    }
        x_point
}

/// The decoder's `norm_up`, the final x4 expand, its LayerNorm and the four
/// heads, fused per token, writing the quality, angle and width planes.
fn heads<N: Numerics, O: Observer>(
    net: &Network<'_, N::Weight>,
    cfg: &ModelConfig,
    plan: &MemoryPlan,
    arena: &mut [u8],
    x_point: Point,
    ctx: &mut Ctx<'_, O>,
) {
    let h = &plan.head;
    let [x, quality, angle, width, row, tile_in, tile_out] = carve(
        arena,
        [
            plan.x,
            plan.quality,
            plan.angle,
            plan.width,
            h.row,
            h.tile_in,
            h.tile_out,
        ],
    );
    let x: &[N::Act] = typed(x);
    let (quality, angle, width): (&mut [N::Quality], &mut [N::Angle], &mut [N::Width]) =
        (typed(quality), typed(angle), typed(width));
    let (row, tile_in, tile_out): (&mut [f32], &mut [N::KernelIn], &mut [f32]) =
        (typed(row), typed(tile_in), typed(tile_out));
    let c = cfg.embed_dim as usize;
    let n = 16 * c;
    let s_x = ctx.scales.scale(x_point);
    let map = ctx.scales.maps();
    let head = |j: usize| &net.heads[j * c..(j + 1) * c];
    let tokens = GRID * GRID;
    let mut start = 0;
    while start < tokens {
                let m = TILE_ROWS.min(tokens - start);
        let mut row_scales = [0.0f32; TILE_ROWS];
        for r in 0..m {
            let row = &mut row[..c];
            load_row::<N>(&x[(start + r) * c..][..c], s_x, row);
            layer_norm(row, &net.norm_up, ctx.eps);
            ctx.obs.observe(Point::NormUp, start + r, row);
            row_scales[r] = kernel_row_scaled::<N>(row, &mut tile_in[r * c..][..c]);
        }
        let out = &mut tile_out[..m * n];
        N::gemm(
            ctx.kernels,
            &tile_in[..m * c],
            &row_scales[..m],
            m,
            &net.up.expand,
            out,
            false,
        );
        for r in 0..m {
            for q in 0..16 {
                let p = 16 * (start + r) + q;
                let row = &mut row[..c];
                row.copy_from_slice(&out[r * n + q * c..][..c]);
                layer_norm(row, &net.up.norm, ctx.eps);
                let v = [
                    dot(row, head(0)),
                    dot(row, head(1)),
                    dot(row, head(2)),
                    dot(row, head(3)),
                ];
                for (j, value) in v.iter().enumerate() {
                    ctx.obs
                        .observe(Point::Head(j as u8), p, core::slice::from_ref(value));
                }
                quality[p] = MapElem::encode(v[0], map.quality);
                angle[p] = MapElem::encode(crate::postprocess::pixel_angle(v[1], v[2]), map.angle);
                width[p] = MapElem::encode(v[3], map.width);
            }
        }
        start += m;
    }
}
