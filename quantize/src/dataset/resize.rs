//! scikit-image `transform.resize` with its defaults, as the reference's Jacquard loader
//! calls it: `resize(img, (224, 224), preserve_range=True)`.
//!
//! What scikit-image (0.19 and later; earlier versions differ only in rounding) does
//! for a down-sizing call with `order=1, mode='reflect', anti_aliasing=None`:
//!
//! 1. `anti_aliasing` defaults to true because the output is smaller than the input.
//! 2. The image is converted to float with `preserve_range`: `float32` stays `float32`,
//!    integer images become `float64` without rescaling.
//! 3. `ndi.gaussian_filter(image, sigma, mode='mirror', truncate=4.0)` with
//!    `sigma = max(0, (in / out - 1) / 2)` per axis (`'reflect'` is numpy's name for
//!    scipy's `'mirror'`: `d c b | a b c d | c b a`). The filter is separable, axis 0
//!    first, and each pass stores its result in the image's float type.
//! 4. `ndi.zoom(filtered, out / in, order=1, mode='mirror', grid_mode=True)`: output
//!    pixel `o` samples the input at `(o + 0.5) * in / out - 0.5`, bilinearly.
//! 5. The result is clipped to the input's `[min, max]`.

/// Floating type that scikit-image computes in, and stores each stage's result in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Storage {
    /// `float32` input (depth maps): every stage rounds to `f32`.
    F32,
    /// Integer input (RGB8), converted to `float64`.
    F64,
}

impl Storage {
    fn store(self, v: f64) -> f64 {
        match self {
            Storage::F32 => v as f32 as f64,
            Storage::F64 => v,
        }
    }
}

/// scipy's `_gaussian_kernel1d(sigma, 0, radius)` with `radius = int(4 * sigma + 0.5)`:
/// the taps for offsets `0..=radius` (the kernel is symmetric). Empty for `sigma <= 0`.
pub fn gaussian_kernel(sigma: f64) -> Vec<f64> {
    if sigma.is_nan() || sigma <= 0.0 {
        return Vec::new();
    }
    let radius = (4.0 * sigma + 0.5) as usize;
    let sigma2 = sigma * sigma;
    let full: Vec<f64> = (-(radius as i64)..=radius as i64)
        .map(|x| (-0.5 / sigma2 * (x * x) as f64).exp())
        .collect();
    let sum: f64 = full.iter().sum();
    full[radius..].iter().map(|w| w / sum).collect()
}

/// scipy's `'mirror'` extension: index `i` of a line of length `n`, reflected about the
/// first and last samples (which are not repeated).
fn mirror(i: i64, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let period = 2 * (n as i64 - 1);
    let mut k = i.rem_euclid(period);
    if k >= n as i64 {
        k = period - k;
    }
    k as usize
}

/// One `correlate1d` pass of a symmetric kernel along a line of `n` samples with stride
/// `stride`, starting at `base`, written into `out` at the same positions. scipy sums a
/// symmetric kernel as `x[i] * w[0] + sum_j (x[i+j] + x[i-j]) * w[j]`.
fn filter_line(
    src: &[f64],
    out: &mut [f64],
    base: usize,
    stride: usize,
    n: usize,
    taps: &[f64],
    storage: Storage,
) {
    let at = |i: i64| src[base + mirror(i, n) * stride];
    for i in 0..n {
        let ii = i as i64;
        let mut acc = at(ii) * taps[0];
        for (j, w) in taps.iter().enumerate().skip(1) {
            acc += (at(ii + j as i64) + at(ii - j as i64)) * w;
        }
        out[base + i * stride] = storage.store(acc);
    }
}

/// Gaussian filter of an interleaved `height x width x channels` image, separable, rows
/// axis first, channels unfiltered (their sigma is 0), `'mirror'` edges.
pub fn gaussian_filter(
    img: &[f64],
    height: usize,
    width: usize,
    channels: usize,
    sigma: (f64, f64),
    storage: Storage,
) -> Vec<f64> {
    assert_eq!(img.len(), height * width * channels);
    let mut cur = img.to_vec();
    let row_taps = gaussian_kernel(sigma.0);
    if !row_taps.is_empty() {
        let mut next = vec![0.0; cur.len()];
        for c in 0..width {
            for ch in 0..channels {
                let base = c * channels + ch;
                filter_line(
                    &cur,
                    &mut next,
                    base,
                    width * channels,
                    height,
                    &row_taps,
                    storage,
                );
            }
        }
        cur = next;
    }
    let col_taps = gaussian_kernel(sigma.1);
    if !col_taps.is_empty() {
        let mut next = vec![0.0; cur.len()];
        for r in 0..height {
            for ch in 0..channels {
                let base = r * width * channels + ch;
                filter_line(&cur, &mut next, base, channels, width, &col_taps, storage);
            }
        }
        cur = next;
    }
    cur
}

/// Where output pixel `o` samples the input along an axis of `n_in -> n_out` pixels
/// (`grid_mode=True`: pixel centres map to pixel centres).
pub fn source_coordinate(o: usize, n_in: usize, n_out: usize) -> f64 {
    (o as f64 + 0.5) * (n_in as f64 / n_out as f64) - 0.5
}

/// Bilinear (order-1 spline) sampling positions along one axis: the two input indices
/// (mirrored at the edges) and their weights.
fn linear_taps(o: usize, n_in: usize, n_out: usize) -> [(usize, f64); 2] {
    let x = source_coordinate(o, n_in, n_out);
    let start = x.floor();
    let t = x - start;
    let s = start as i64;
    [(mirror(s, n_in), 1.0 - t), (mirror(s + 1, n_in), t)]
}

/// `ndi.zoom(order=1, mode='mirror', grid_mode=True)` of an interleaved image.
pub fn zoom_linear(
    img: &[f64],
    height: usize,
    width: usize,
    channels: usize,
    out_height: usize,
    out_width: usize,
    storage: Storage,
) -> Vec<f64> {
    assert_eq!(img.len(), height * width * channels);
    let rows: Vec<_> = (0..out_height)
        .map(|o| linear_taps(o, height, out_height))
        .collect();
    let cols: Vec<_> = (0..out_width)
        .map(|o| linear_taps(o, width, out_width))
        .collect();
    let mut out = Vec::with_capacity(out_height * out_width * channels);
    for &[(r0, wr0), (r1, wr1)] in &rows {
        for &[(c0, wc0), (c1, wc1)] in &cols {
            for ch in 0..channels {
                let px = |r: usize, c: usize| img[(r * width + c) * channels + ch];
                // scipy accumulates coefficient * w_row * w_col, last axis fastest.
                let v = px(r0, c0) * wr0 * wc0
                    + px(r0, c1) * wr0 * wc1
                    + px(r1, c0) * wr1 * wc0
                    + px(r1, c1) * wr1 * wc1;
                out.push(storage.store(v));
            }
        }
    }
    out
}

/// `skimage.transform.resize(img, (out_height, out_width), preserve_range=True)` of an
/// interleaved `height x width x channels` image, with the defaults listed in the
/// module documentation. The result is interleaved the same way.
pub fn resize(
    img: &[f64],
    height: usize,
    width: usize,
    channels: usize,
    out_height: usize,
    out_width: usize,
    storage: Storage,
) -> Vec<f64> {
    assert!(height > 0 && width > 0 && channels > 0 && out_height > 0 && out_width > 0);
    let img: Vec<f64> = img.iter().map(|&v| storage.store(v)).collect();
    let factors = (
        height as f64 / out_height as f64,
        width as f64 / out_width as f64,
    );
    let downsizing = out_height < height || out_width < width;
    let filtered = if downsizing {
        let sigma = (
            ((factors.0 - 1.0) / 2.0).max(0.0),
            ((factors.1 - 1.0) / 2.0).max(0.0),
        );
        gaussian_filter(&img, height, width, channels, sigma, storage)
    } else {
        img.clone()
    };
    let mut out = zoom_linear(
        &filtered, height, width, channels, out_height, out_width, storage,
    );
    // _clip_warp_output: clip to the (unfiltered) input's range.
    let (lo, hi) = img
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    if lo <= hi {
        for v in &mut out {
            *v = v.clamp(lo, hi);
        }
    }
    out
}

/// [`resize`] of a single-channel `f32` image (a depth map), computed as scikit-image
/// computes a `float32` image.
pub fn resize_f32(
    img: &[f32],
    height: usize,
    width: usize,
    out_height: usize,
    out_width: usize,
) -> Vec<f32> {
    let wide: Vec<f64> = img.iter().map(|&v| v as f64).collect();
    resize(&wide, height, width, 1, out_height, out_width, Storage::F32)
        .into_iter()
        .map(|v| v as f32)
        .collect()
}

/// [`resize`] of an interleaved RGB8 image, then `.astype(np.uint8)` (truncation), as the
/// reference's `Image.resize` does.
pub fn resize_rgb8(
    img: &[u8],
    height: usize,
    width: usize,
    out_height: usize,
    out_width: usize,
) -> Vec<u8> {
    let wide: Vec<f64> = img.iter().map(|&v| v as f64).collect();
    resize(&wide, height, width, 3, out_height, out_width, Storage::F64)
        .into_iter()
        .map(|v| v as u8)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernel_matches_scipy_radius_and_normalisation() {
        let sigma = (1024.0 / 224.0 - 1.0) / 2.0;
        let k = gaussian_kernel(sigma);
        assert_eq!(k.len(), 8, "radius int(4 * 1.7857 + 0.5) = 7");
        let total = k[0] + 2.0 * k[1..].iter().sum::<f64>();
        assert!((total - 1.0).abs() < 1e-15);
        assert!(gaussian_kernel(0.0).is_empty());
    }

    #[test]
    fn mirror_indices() {
        let got: Vec<usize> = (-3..7).map(|i| mirror(i, 4)).collect();
        assert_eq!(got, [3, 2, 1, 0, 1, 2, 3, 2, 1, 0]);
        assert_eq!(mirror(-5, 1), 0);
    }

    #[test]
    fn coordinates_map_pixel_centres() {
        assert!((source_coordinate(0, 1024, 224) - (0.5 * 1024.0 / 224.0 - 0.5)).abs() < 1e-12);
        assert_eq!(source_coordinate(3, 10, 10), 3.0);
    }
}
