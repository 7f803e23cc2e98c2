//! The authors' key names and shapes, configuration inference and validation.

use std::collections::{BTreeMap, BTreeSet};

use tfgrasp_core::config::{DepthNorm, ExpandLayout, ModelConfig, IMAGE_SIZE, STAGES};

use super::{Checkpoint, DType, ImportError, Tensor};

/// Names shown in an error listing.
const SHOW: usize = 6;

/// The buffer (f32, `[1]`, value 1) that marks a state dict of the
/// pixel-shuffle PatchExpand variant (`TFGrasp(shuffle=True)` in
/// `weights/train/model.py`); the reference layout has no such key.
pub const SHUFFLE_KEY: &str = "expand_pixel_shuffle";

/// The buffer (f32, `[1]`, value 1) that marks a state dict trained on the
/// table-surface depth input (`train.py --input table` in `weights/train/`,
/// [`DepthNorm::TableSurface`]); the reference's mean input has no such key.
pub const TABLE_KEY: &str = "input_table_surface";

/// One Swin block: its key prefix, channels, heads, token-grid side.
struct Block {
    prefix: String,
    dim: usize,
    heads: usize,
    side: usize,
    odd: bool,
}

impl Block {
    /// Effective window and shift, as `SwinTransformerBlock.__init__` sets
    /// them: a grid no larger than the window is one unshifted window.
    fn window_shift(&self, cfg: &ModelConfig) -> (usize, usize) {
        let w = (cfg.window_size as usize).max(1);
        if self.side <= w {
            (self.side, 0)
        } else {
            (w, if self.odd { w / 2 } else { 0 })
        }
    }
}

fn grid(cfg: &ModelConfig) -> usize {
    (cfg.img_size as usize) / (cfg.patch_size as usize).max(1)
}

fn blocks(cfg: &ModelConfig) -> Vec<Block> {
    let c = cfg.embed_dim as usize;
    let g = grid(cfg);
    let mut out = Vec::new();
    let mut push = |prefix: String, stage: usize| {
        for j in 0..cfg.depths[stage] as usize {
            out.push(Block {
                prefix: format!("{prefix}.blocks.{j}"),
                dim: c << stage,
                heads: cfg.num_heads[stage] as usize,
                side: g >> stage,
                odd: j % 2 == 1,
            });
        }
    };
    for i in 0..STAGES {
        push(format!("layers.{i}"), i);
    }
    for k in 1..STAGES {
        push(format!("layers_up.{k}"), STAGES - 1 - k);
    }
    out
}

/// Every learned tensor of `SwinTransformerSys` for `cfg`, with the
/// authors' key names and PyTorch shapes, in definition order.
pub fn expected_tensors(cfg: &ModelConfig) -> Vec<(String, Vec<usize>)> {
    let c = cfg.embed_dim as usize;
    let p = cfg.patch_size as usize;
    let mlp = cfg.mlp_ratio as usize;
    let mut v: Vec<(String, Vec<usize>)> = Vec::new();
    let mut t = |name: String, shape: &[usize]| v.push((name, shape.to_vec()));
    let norm = |t: &mut dyn FnMut(String, &[usize]), prefix: &str, d: usize| {
        t(format!("{prefix}.weight"), &[d]);
        t(format!("{prefix}.bias"), &[d]);
    };

    t(
        "patch_embed.proj.weight".into(),
        &[c, cfg.in_chans as usize, p, p],
    );
    t("patch_embed.proj.bias".into(), &[c]);
    norm(&mut t, "patch_embed.norm", c);

    let all = blocks(cfg);
    let block = |t: &mut dyn FnMut(String, &[usize]), b: &Block| {
        let (w, _) = b.window_shift(cfg);
        let (pre, d) = (&b.prefix, b.dim);
        norm(t, &format!("{pre}.norm1"), d);
        t(
            format!("{pre}.attn.relative_position_bias_table"),
            &[(2 * w - 1) * (2 * w - 1), b.heads],
        );
        t(format!("{pre}.attn.qkv.weight"), &[3 * d, d]);
        t(format!("{pre}.attn.qkv.bias"), &[3 * d]);
        t(format!("{pre}.attn.proj.weight"), &[d, d]);
        t(format!("{pre}.attn.proj.bias"), &[d]);
        norm(t, &format!("{pre}.norm2"), d);
        t(format!("{pre}.mlp.fc1.weight"), &[mlp * d, d]);
        t(format!("{pre}.mlp.fc1.bias"), &[mlp * d]);
        t(format!("{pre}.mlp.fc2.weight"), &[d, mlp * d]);
        t(format!("{pre}.mlp.fc2.bias"), &[d]);
    };
    let in_layer = |b: &Block, layer: &str| b.prefix.starts_with(&format!("{layer}.blocks."));

    for i in 0..STAGES {
        let d = c << i;
        for b in all.iter().filter(|b| in_layer(b, &format!("layers.{i}"))) {
            block(&mut t, b);
        }
        if i + 1 < STAGES {
            // PatchMerging: LayerNorm(4C) then Linear 4C -> 2C without bias.
            t(
                format!("layers.{i}.downsample.reduction.weight"),
                &[2 * d, 4 * d],
            );
            norm(&mut t, &format!("layers.{i}.downsample.norm"), 4 * d);
        }
    }
    let bottom = c << (STAGES - 1);
    norm(&mut t, "norm", bottom);

    // Decoder step 0: PatchExpand of the bottleneck (Linear C -> 2C, norm C/2).
    t("layers_up.0.expand.weight".into(), &[2 * bottom, bottom]);
    norm(&mut t, "layers_up.0.norm", bottom / 2);
    for k in 1..STAGES {
        let d = c << (STAGES - 1 - k);
        for b in all
            .iter()
            .filter(|b| in_layer(b, &format!("layers_up.{k}")))
        {
            block(&mut t, b);
        }
        if k + 1 < STAGES {
            t(format!("layers_up.{k}.upsample.expand.weight"), &[2 * d, d]);
            norm(&mut t, &format!("layers_up.{k}.upsample.norm"), d / 2);
        }
    }
    for k in 1..STAGES {
        let d = c << (STAGES - 1 - k);
        t(format!("concat_back_dim.{k}.weight"), &[d, 2 * d]);
        t(format!("concat_back_dim.{k}.bias"), &[d]);
    }
    norm(&mut t, "norm_up", c);
    // FinalPatchExpand_X4: Linear C -> 16C, norm C.
    t("up.expand.weight".into(), &[p * p * c, c]);
    norm(&mut t, "up.norm", c);
    for head in ["pos", "cos", "sin", "width"] {
        t(format!("{head}_output.weight"), &[1, c, 1, 1]);
    }
    v
}

/// The marker buffers ([`SHUFFLE_KEY`], [`TABLE_KEY`]) a state dict of `cfg` has.
fn markers(cfg: &ModelConfig) -> impl Iterator<Item = &'static str> {
    let shuffle = cfg.expand_layout == ExpandLayout::PixelShuffle;
    let table = cfg.depth_norm == DepthNorm::TableSurface;
    [(shuffle, SHUFFLE_KEY), (table, TABLE_KEY)]
        .into_iter()
        .filter_map(|(has, key)| has.then_some(key))
}

/// The buffers a state dict may carry besides the learned tensors: every
/// block's `attn.relative_position_index` (i64) and, for shifted blocks only,
/// `attn_mask` (f32, windows x tokens x tokens); none of these is required.
/// A pixel-shuffle configuration also has [`SHUFFLE_KEY`], and a table-surface
/// one [`TABLE_KEY`]: they name the layout and the input, and so are required
/// ([`infer_config`] reads both from them).
pub fn expected_buffers(cfg: &ModelConfig) -> Vec<(String, Vec<usize>, DType)> {
    let mut v = Vec::new();
    for key in markers(cfg) {
        v.push((key.to_string(), vec![1], DType::F32));
    }
    for b in blocks(cfg) {
        let (w, shift) = b.window_shift(cfg);
        let n = w * w;
        v.push((
            format!("{}.attn.relative_position_index", b.prefix),
            vec![n, n],
            DType::I64,
        ));
        if shift > 0 {
            let nw = (b.side / w) * (b.side / w);
            v.push((
                format!("{}.attn_mask", b.prefix),
                vec![nw, n, n],
                DType::F32,
            ));
        }
    }
    v
}

/// Standard Swin relative position index for a `w` x `w` window:
/// `(dr + w - 1) * (2w - 1) + (dc + w - 1)` for tokens in row-major order.
pub fn derive_relative_position_index(w: usize) -> Vec<i64> {
    let n = w * w;
    let w = w as i64;
    let mut v = Vec::with_capacity(n * n);
    for i in 0..n as i64 {
        for j in 0..n as i64 {
            let dr = i / w - j / w + w - 1;
            let dc = i % w - j % w + w - 1;
            v.push(dr * (2 * w - 1) + dc);
        }
    }
    v
}

/// Standard Swin shifted-window mask for a `side` x `side` grid: the grid is
/// cut into 3 x 3 regions at `side - w` and `side - shift`; within each window
/// (windows and tokens in row-major order) a pair of tokens from different
/// regions gets -100, others 0.
pub fn derive_attn_mask(side: usize, w: usize, shift: usize) -> Vec<f32> {
    let region = |x: usize| {
        if x < side.saturating_sub(w) {
            0
        } else if x < side.saturating_sub(shift) {
            1
        } else {
            2
        }
    };
    let per = side / w.max(1);
    let n = w * w;
    let mut v = Vec::with_capacity(per * per * n * n);
    for wr in 0..per {
        for wc in 0..per {
            let ids: Vec<usize> = (0..n)
                .map(|t| region(wr * w + t / w) * 3 + region(wc * w + t % w))
                .collect();
            for &a in &ids {
                for &b in &ids {
                    v.push(if a == b { 0.0 } else { -100.0 });
                }
            }
        }
    }
    v
}

fn describe(t: &Tensor) -> String {
    format!("{:?} {}", t.shape, t.dtype())
}

fn examples(ck: &Checkpoint) -> Vec<String> {
    ck.tensors.keys().take(SHOW).cloned().collect()
}

fn infer_err<T>(msg: impl Into<String>) -> Result<T, ImportError> {
    Err(ImportError::Infer(msg.into()))
}

fn shape_of<'a>(ck: &'a Checkpoint, name: &str) -> Result<&'a [usize], ImportError> {
    match ck.get(name) {
        Some(t) => Ok(&t.shape),
        None => infer_err(format!("`{name}` is missing")),
    }
}

fn narrow<T: TryFrom<usize>>(v: usize, what: &str) -> Result<T, ImportError> {
    T::try_from(v).or_else(|_| infer_err(format!("{what} {v} is out of range")))
}

/// Derives the configuration from the tensor shapes and checks that the
/// engine runs it.
///
/// `in_chans`, `embed_dim` and the patch size come from
/// `patch_embed.proj.weight` ([embed, in_chans, p, p]); depths from the
/// `layers.{i}.blocks.{j}` keys; heads from each stage's first
/// `relative_position_bias_table` ([(2w-1)^2, heads]), which also gives the
/// window; the MLP ratio from `mlp.fc1`; the image side from stage 0's
/// `attn_mask` window count when present (224 otherwise); the PatchExpand
/// layout from the presence of [`SHUFFLE_KEY`], the depth normalisation from
/// that of [`TABLE_KEY`]. LayerNorm epsilon is not stored: the reference's 1e-5
/// is assumed.
pub fn infer_config(ck: &Checkpoint) -> Result<ModelConfig, ImportError> {
    let Some(pe) = ck.get("patch_embed.proj.weight") else {
        return Err(ImportError::NotTfGrasp {
            examples: examples(ck),
        });
    };
    let [embed, in_chans, p, p2] = pe.shape[..] else {
        return infer_err(format!(
            "`patch_embed.proj.weight` has shape {:?}, expected [embed, in_chans, p, p]",
            pe.shape
        ));
    };
    if p != p2 || p == 0 {
        return infer_err(format!("non-square patch {p}x{p2}"));
    }
    let mut cfg = ModelConfig::new(narrow(in_chans, "in_chans")?, narrow(embed, "embed_dim")?);
    cfg.patch_size = narrow(p, "patch size")?;

    // Blocks per stage, from `layers.{i}.blocks.{j}.` keys.
    let mut stages: BTreeMap<usize, BTreeSet<usize>> = BTreeMap::new();
    for k in ck.tensors.keys() {
        let Some(rest) = k.strip_prefix("layers.") else {
            continue;
        };
        let mut parts = rest.split('.');
        let Some(Ok(i)) = parts.next().map(str::parse::<usize>) else {
            continue;
        };
        let blocks = stages.entry(i).or_default();
        if let (Some("blocks"), Some(Ok(j))) = (parts.next(), parts.next().map(str::parse)) {
            blocks.insert(j);
        }
    }
    let found: Vec<usize> = stages.keys().copied().collect();
    if found != (0..STAGES).collect::<Vec<_>>() {
        return infer_err(format!(
            "encoder stages `layers.N` found: {found:?}; the TF-Grasp family has {STAGES} (0..{})",
            STAGES - 1
        ));
    }
    for (i, blocks) in &stages {
        let depth = blocks.len();
        if blocks.iter().copied().ne(0..depth) {
            return infer_err(format!(
                "`layers.{i}` has blocks {blocks:?}, not numbered 0..{depth}"
            ));
        }
        cfg.depths[*i] = narrow(depth, "depth")?;
    }

    for i in 0..STAGES {
        if cfg.depths[i] == 0 {
            continue; // validate() reports the depths
        }
        let table = shape_of(
            ck,
            &format!("layers.{i}.blocks.0.attn.relative_position_bias_table"),
        )?;
        let [rows, heads] = table[..] else {
            return infer_err(format!(
                "`layers.{i}.blocks.0.attn.relative_position_bias_table` has shape {table:?}, \
                 expected [(2w-1)^2, heads]"
            ));
        };
        cfg.num_heads[i] = narrow(heads, "head count")?;
        if i == 0 {
            let s = (rows as f64).sqrt().round() as usize;
            if s.checked_mul(s) != Some(rows) || s & 1 == 0 {
                return infer_err(format!(
                    "relative position table of {rows} rows is not (2w-1)^2"
                ));
            }
            cfg.window_size = narrow(s.div_ceil(2), "window")?;
        }
    }
    if cfg.depths[0] > 0 {
        let fc1 = shape_of(ck, "layers.0.blocks.0.mlp.fc1.weight")?;
        if let [hidden, d] = fc1[..] {
            if d == 0 || hidden % d != 0 {
                return infer_err(format!("`layers.0.blocks.0.mlp.fc1.weight` is {fc1:?}"));
            }
            cfg.mlp_ratio = narrow(hidden / d, "mlp ratio")?;
        } else {
            return infer_err(format!("`layers.0.blocks.0.mlp.fc1.weight` is {fc1:?}"));
        }
    }
    if ck.get(SHUFFLE_KEY).is_some() {
        cfg.expand_layout = ExpandLayout::PixelShuffle;
    }
    if ck.get(TABLE_KEY).is_some() {
        cfg.depth_norm = DepthNorm::TableSurface;
    }
    cfg.img_size = IMAGE_SIZE as u16;
    if let Some(mask) = ck.get("layers.0.blocks.1.attn_mask") {
        if let Some(&nw) = mask.shape.first() {
            let per = (nw as f64).sqrt().round() as usize;
            if per.checked_mul(per) == Some(nw) {
                let side = per
                    .saturating_mul(cfg.window_size as usize)
                    .saturating_mul(cfg.patch_size as usize);
                cfg.img_size = narrow(side, "image size")?;
            }
        }
    }
    cfg.validate()
        .map_err(|error| ImportError::Config { config: cfg, error })?;
    Ok(cfg)
}

fn first_diff<T: PartialEq + std::fmt::Debug>(found: &[T], want: &[T]) -> Option<String> {
    found
        .iter()
        .zip(want)
        .position(|(a, b)| a != b)
        .map(|i| format!("element {i} is {:?}, expected {:?}", found[i], want[i]))
}

/// Checks `ck` against `cfg`: every learned tensor present with its shape
/// and f32 type, nothing else but the known buffers, and the buffers (when
/// present) equal to the standard derivation.
pub fn validate(ck: &Checkpoint, cfg: &ModelConfig) -> Result<(), ImportError> {
    cfg.validate().map_err(|error| ImportError::Config {
        config: *cfg,
        error,
    })?;
    let expected = expected_tensors(cfg);
    let buffers = expected_buffers(cfg);
    let known: BTreeSet<&str> = expected
        .iter()
        .map(|(n, _)| n.as_str())
        .chain(buffers.iter().map(|(n, ..)| n.as_str()))
        .collect();
    if !expected.iter().any(|(n, _)| ck.tensors.contains_key(n)) {
        return Err(ImportError::NotTfGrasp {
            examples: examples(ck),
        });
    }
    let missing: Vec<&String> = expected
        .iter()
        .map(|(n, _)| n)
        .filter(|n| !ck.tensors.contains_key(*n))
        .collect();
    if !missing.is_empty() {
        return Err(ImportError::Missing {
            names: missing.iter().take(SHOW).map(|s| s.to_string()).collect(),
            count: missing.len(),
        });
    }
    let extra: Vec<&String> = ck
        .tensors
        .keys()
        .filter(|k| !known.contains(k.as_str()))
        .collect();
    if !extra.is_empty() {
        return Err(ImportError::Unexpected {
            names: extra.iter().take(SHOW).map(|s| s.to_string()).collect(),
            count: extra.len(),
        });
    }
    let check = |name: &str, shape: &[usize], dtype: DType| -> Result<(), ImportError> {
        match ck.get(name) {
            Some(t) if t.shape != shape || t.dtype() != dtype => Err(ImportError::Shape {
                name: name.to_string(),
                expected: format!("{shape:?} {dtype}"),
                found: describe(t),
            }),
            _ => Ok(()),
        }
    };
    for (name, shape) in &expected {
        check(name, shape, DType::F32)?;
    }
    for (name, shape, dtype) in &buffers {
        check(name, shape, *dtype)?;
    }
    for key in markers(cfg) {
        match ck.f32(key) {
            None => {
                return Err(ImportError::Missing {
                    names: vec![key.to_string()],
                    count: 1,
                })
            }
            Some([1.0]) => {}
            Some(found) => {
                return Err(ImportError::BufferMismatch {
                    name: key.to_string(),
                    msg: format!("holds {found:?}, expected [1.0]"),
                })
            }
        }
    }
    for b in blocks(cfg) {
        let (w, shift) = b.window_shift(cfg);
        let name = format!("{}.attn.relative_position_index", b.prefix);
        if let Some(found) = ck.get(&name).and_then(Tensor::as_i64) {
            if let Some(msg) = first_diff(found, &derive_relative_position_index(w)) {
                return Err(ImportError::BufferMismatch { name, msg });
            }
        }
        let name = format!("{}.attn_mask", b.prefix);
        if let Some(found) = ck.get(&name).and_then(Tensor::as_f32) {
            let want = derive_attn_mask(b.side, w, shift);
            if let Some(msg) = first_diff(found, &want) {
                return Err(ImportError::BufferMismatch { name, msg });
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_count_and_shapes() {
        let cfg = ModelConfig::RGBD_C24;
        let e = expected_tensors(&cfg);
        // 14 blocks x 13 + patch embed 4 + 3 merges x 3 + norm 2 + expand 3
        // + 2 upsamples x 3 + concat 6 + norm_up 2 + up 3 + heads 4.
        assert_eq!(e.len(), 14 * 13 + 4 + 9 + 2 + 3 + 6 + 6 + 2 + 3 + 4);
        let b = expected_buffers(&cfg);
        assert_eq!(b.len(), 14 + 6);
        assert_eq!(e.len() + b.len(), 241);
        let get = |n: &str| e.iter().find(|(k, _)| k == n).unwrap().1.clone();
        assert_eq!(get("layers_up.0.expand.weight"), [384, 192]);
        assert_eq!(get("layers_up.2.upsample.norm.weight"), [24]);
        assert_eq!(get("up.expand.weight"), [384, 24]);
        assert_eq!(
            get("layers_up.1.blocks.0.attn.relative_position_bias_table"),
            [169, 4]
        );
        assert!(!b.iter().any(|(n, ..)| n == "layers.3.blocks.1.attn_mask"));
        assert!(b
            .iter()
            .any(|(n, s, _)| n == "layers_up.3.blocks.1.attn_mask" && s[0] == 64));
    }

    #[test]
    fn derivations() {
        let idx = derive_relative_position_index(7);
        assert_eq!(idx.len(), 49 * 49);
        assert_eq!(idx[0], 84); // same token: centre of the 13x13 table
        assert_eq!(idx[48], 0); // token 0 vs token 48: (-6, -6)
        assert_eq!(*idx.iter().max().unwrap(), 168);
        let m = derive_attn_mask(14, 7, 3);
        assert_eq!(m.len(), 4 * 49 * 49);
        // Window 0 is one region: no masking.
        assert!(m[..49 * 49].iter().all(|&v| v == 0.0));
        // Window 3 (bottom right) has 4 regions: token 0 vs token 48 masked.
        assert_eq!(m[3 * 49 * 49 + 48], -100.0);
        assert_eq!(m[3 * 49 * 49 + 1], 0.0);
    }
}
