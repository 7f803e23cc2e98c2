//! Small, fast cases of the core's portable paths, for Miri (`cargo +nightly miri test
//! -p tfgrasp-core --test miri_paths`, a step of `.ci/run`): blob parsing and the casts
//! into the caller's bytes, the memory plan, pre- and post-processing, the portable
//! kernels. The full-size tests elsewhere take hours under Miri; these take well under
//! a second natively and about five minutes there in all. (The SIMD kernels are out of Miri's reach:
//! `Kernels::detect` returns the portable ones under `cfg(miri)`.)

use tfgrasp_core::blob::{BlobError, BASE_ALIGN, FORMAT_VERSION, MAGIC};
use tfgrasp_core::config::{IMAGE_SIZE, MAP_PIXELS};
use tfgrasp_core::kernels::Kernels;
use tfgrasp_core::maps::{GraspMaps, MapScales};
use tfgrasp_core::network::Matrix;
use tfgrasp_core::plan::MemoryPlan;
use tfgrasp_core::postprocess::{detect_grasps, PostParams};
use tfgrasp_core::preprocess::{prepare_depth, Crop, DepthFrame, PreprocessError};
use tfgrasp_core::{DepthNorm, Model, ModelConfig, Precision};

/// `len` bytes at a 16-byte aligned address, in `words`.
fn aligned<'a>(words: &'a mut Vec<u128>, bytes: &[u8], skew: usize) -> &'a [u8] {
    *words = vec![0; (bytes.len() + skew).div_ceil(16)];
    let all: &mut [u8] = bytemuck::cast_slice_mut(words);
    all[skew..skew + bytes.len()].copy_from_slice(bytes);
    &all[skew..skew + bytes.len()]
}

#[test]
fn blob_prefixes_are_typed_errors() {
    let mut words = Vec::new();
    assert_eq!(
        Model::from_bytes(aligned(&mut words, b"", 0)).err(),
        Some(BlobError::Truncated)
    );
    let mut bytes = MAGIC.to_vec();
    bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    bytes.resize(64, 0);
    // Preamble announcing a header longer than the file.
    bytes[6..10].copy_from_slice(&u32::MAX.to_le_bytes());
    let err = Model::from_bytes(aligned(&mut words, &bytes, 0)).err();
    assert!(
        matches!(
            err,
            Some(BlobError::Truncated | BlobError::MalformedHeader | BlobError::ChecksumMismatch)
        ),
        "{err:?}"
    );
    let mut wrong = bytes.clone();
    wrong[..4].copy_from_slice(b"PK\x03\x04");
    assert_eq!(
        Model::from_bytes(aligned(&mut words, &wrong, 0)).err(),
        Some(BlobError::BadMagic)
    );
    let mut version = bytes.clone();
    version[4..6].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
    assert!(matches!(
        Model::from_bytes(aligned(&mut words, &version, 0)).err(),
        Some(BlobError::UnsupportedVersion(_))
    ));
    // The same bytes at an address off the alignment the casts need.
    let err = Model::from_bytes(aligned(&mut words, &bytes, BASE_ALIGN / 2)).err();
    assert!(
        matches!(
            err,
            Some(
                BlobError::MisalignedBlob
                    | BlobError::Truncated
                    | BlobError::MalformedHeader
                    | BlobError::ChecksumMismatch
            )
        ),
        "{err:?}"
    );
}

#[test]
fn memory_plans_fit_their_arenas() {
    for cfg in [ModelConfig::DEPTH_C24, ModelConfig::new(1, 8)] {
        for precision in [Precision::F32, Precision::F16, Precision::Int8] {
            let plan = MemoryPlan::new(&cfg, precision);
            assert!(plan.working_bytes() <= plan.arena_bytes());
            let parts: usize = plan.breakdown().iter().map(|p| p.2).sum();
            assert!(parts > 0);
        }
    }
}

#[test]
fn portable_kernels_match_plain_sums() {
    let (m, n, k) = (3usize, 5usize, 7usize);
    let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
    let w: Vec<f32> = (0..n * k).map(|i| (i as f32 * 0.11).cos()).collect();
    let mat = Matrix {
        rows: n,
        cols: k,
        stride: k,
        data: &w,
        scales: &[],
        panels: None,
        pairs: false,
    };
    let mut out = vec![0.0f32; m * n];
    (Kernels::PORTABLE.f32)(&a, m, &mat, &mut out, false);
    for i in 0..m {
        for j in 0..n {
            let want: f32 = (0..k).map(|x| a[i * k + x] * w[j * k + x]).sum();
            assert!((out[i * n + j] - want).abs() < 1e-5, "{i},{j}");
        }
    }
    let qa: Vec<i8> = (0..m * k)
        .map(|i| (i as i32 * 37 % 255 - 127) as i8)
        .collect();
    let qw: Vec<i8> = (0..n * k)
        .map(|i| (i as i32 * 53 % 255 - 127) as i8)
        .collect();
    let (a_scales, w_scales) = (vec![0.5f32; m], vec![0.25f32; n]);
    let qmat = Matrix {
        rows: n,
        cols: k,
        stride: k,
        data: &qw,
        scales: &w_scales,
        panels: None,
        pairs: false,
    };
    (Kernels::PORTABLE.i8)(&qa, &a_scales, m, &qmat, &mut out, false);
    for i in 0..m {
        for j in 0..n {
            let dot: i32 = (0..k)
                .map(|x| i32::from(qa[i * k + x]) * i32::from(qw[j * k + x]))
                .sum();
            assert_eq!(out[i * n + j], dot as f32 * 0.5 * 0.25, "{i},{j}");
        }
    }
    if cfg!(miri) {
        assert_eq!(Kernels::detect().name, Kernels::PORTABLE.name);
    }
}

/// One small cluster of holes: the seeding sweep visits the whole crop once and the
/// relaxation only the cluster's box (about three minutes under Miri on a busy machine).
#[test]
fn depth_preprocessing_fills_holes_and_checks_the_crop() {
    let (w, h) = (IMAGE_SIZE + 6, IMAGE_SIZE);
    let mut depth: Vec<f32> = (0..w * h).map(|i| 0.6 + (i % w) as f32 * 1e-4).collect();
    for r in 100..103 {
        for c in 50..53 {
            depth[r * w + c] = f32::NAN;
        }
    }
    let frame = DepthFrame::Metres {
        data: &depth,
        width: w,
        height: h,
    };
    let mut out = vec![0.0f32; MAP_PIXELS];
    let stats = prepare_depth(&frame, Crop { top: 0, left: 3 }, DepthNorm::Mean, &mut out).unwrap();
    assert_eq!(stats.filled, 9);
    assert!(out.iter().all(|v| v.is_finite()));
    assert!(matches!(
        prepare_depth(&frame, Crop { top: 1, left: 0 }, DepthNorm::Mean, &mut out),
        Err(PreprocessError::CropOutOfBounds { .. })
    ));
}

/// One peak and no quality blur (sigma 0: blurring a whole 224x224 plane takes Miri
/// over ten minutes, the rest of this case about twenty seconds); the angle and width
/// blurs at the peak still run.
#[test]
fn postprocessing_finds_the_peak() {
    let mut quality = vec![0.0f32; MAP_PIXELS];
    let (pr, pc) = (100usize, 60usize);
    // A pyramid, so the peak survives a narrow blur at its centre.
    for r in pr - 3..=pr + 3 {
        for c in pc - 3..=pc + 3 {
            let ring = r.abs_diff(pr).max(c.abs_diff(pc));
            quality[r * IMAGE_SIZE + c] = 0.9 - 0.1 * ring as f32;
        }
    }
    let angle = vec![0.25f32; MAP_PIXELS];
    let width = vec![0.2f32; MAP_PIXELS];
    let mut maps = GraspMaps {
        quality: &mut quality,
        angle: &angle,
        width: &width,
        scales: MapScales::UNIT,
    };
    let params = PostParams {
        quality_sigma: 0.0,
        angle_sigma: 0.5,
        width_sigma: 0.5,
        ..PostParams::default()
    };
    let mut found = heapless::Vec::<_, 1>::new();
    detect_grasps(&mut maps, &params, &mut found).unwrap();
    let g = found.first().expect("a grasp");
    assert_eq!((g.row, g.col), (pr as f32, pc as f32));
    assert!((g.angle - 0.25).abs() < 1e-5);
    assert!((g.length - 0.2 * params.width_scale).abs() < 1e-3);
}
