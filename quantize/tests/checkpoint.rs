//! Checkpoint import: the reference state dicts, and hand-made broken inputs.

use std::io::Write;
use std::path::PathBuf;

use safetensors::tensor::TensorView;
use safetensors::Dtype;
use tfgrasp_core::config::{DepthNorm, ExpandLayout, ModelConfig};
use tfgrasp_quantize::checkpoint::{
    self, expected_buffers, expected_tensors, from_bytes, infer_config, validate, Checkpoint,
    ImportError, TensorData, SHUFFLE_KEY, TABLE_KEY,
};
use tfgrasp_testdata::shared;

fn reference(folder: &str, file: &str) -> PathBuf {
    let p = shared().join("reference").join(folder).join(file);
    assert!(p.is_file(), "missing fixture {}", p.display());
    p
}

fn meta_config(folder: &str) -> ModelConfig {
    let text = std::fs::read_to_string(reference(folder, "meta.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let c = &v["config"];
    let u = |k: &str| c[k].as_u64().unwrap_or_else(|| panic!("config.{k}"));
    let arr = |k: &str| -> [u8; 4] {
        let a: Vec<u8> = c[k]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_u64().unwrap() as u8)
            .collect();
        a.try_into().unwrap()
    };
    assert_eq!(c["mlp_activation"], "relu");
    ModelConfig {
        in_chans: u("in_chans") as u8,
        embed_dim: u("embed_dim") as u16,
        depths: arr("depths"),
        num_heads: arr("num_heads"),
        window_size: u("window_size") as u8,
        patch_size: u("patch_size") as u8,
        img_size: u("img_size") as u16,
        mlp_ratio: c["mlp_ratio"].as_f64().unwrap() as u8,
        layernorm_eps: c["layernorm_eps"].as_f64().unwrap() as f32,
        expand_layout: tfgrasp_core::ExpandLayout::Reference,
        depth_norm: DepthNorm::Mean,
    }
}

#[test]
fn reference_state_dicts_load_infer_and_validate() {
    for folder in [
        "random_c24_rgbd",
        "trained_c48_d_cornell01",
        "trained_c24_d_cornell01",
    ] {
        let ck = checkpoint::load(&reference(folder, "weights.pt"))
            .unwrap_or_else(|e| panic!("{folder}: {e}"));
        let cfg = infer_config(&ck).unwrap_or_else(|e| panic!("{folder}: {e}"));
        assert_eq!(cfg, meta_config(folder), "{folder}");
        validate(&ck, &cfg).unwrap_or_else(|e| panic!("{folder}: {e}"));
        // Every learned tensor and every buffer is there (the buffers are optional
        // in general, but the reference files carry them all).
        assert_eq!(
            ck.len(),
            expected_tensors(&cfg).len() + expected_buffers(&cfg).len(),
            "{folder}"
        );
    }
}

#[test]
fn reference_pt_equals_safetensors_bit_for_bit() {
    let pt = checkpoint::load(&reference("random_c24_rgbd", "weights.pt")).unwrap();
    let st = checkpoint::load(&reference("random_c24_rgbd", "weights.safetensors")).unwrap();
    assert_eq!(pt.len(), st.len());
    assert_eq!(
        pt.tensors.keys().collect::<Vec<_>>(),
        st.tensors.keys().collect::<Vec<_>>()
    );
    for (name, a) in &pt.tensors {
        let b = &st.tensors[name];
        assert_eq!(a.shape, b.shape, "{name}");
        match (&a.data, &b.data) {
            (TensorData::F32(x), TensorData::F32(y)) => {
                assert!(
                    x.iter()
                        .map(|v| v.to_bits())
                        .eq(y.iter().map(|v| v.to_bits())),
                    "{name} differs"
                );
            }
            (TensorData::I64(x), TensorData::I64(y)) => assert_eq!(x, y, "{name}"),
            _ => panic!("{name}: dtypes differ"),
        }
    }
    let cfg = infer_config(&st).unwrap();
    assert_eq!(cfg, ModelConfig::RGBD_C24);
    validate(&st, &cfg).unwrap();
}

// ---------------------------------------------------------------- hand-made .pt

/// One tensor record of a hand-made state dict.
struct PtTensor<'a> {
    name: &'a str,
    storage: &'a str,
    class: &'a str,
    numel: u64,
    offset: u64,
    size: &'a [u64],
    stride: &'a [u64],
}

fn int(p: &mut Vec<u8>, v: u64) {
    if v < 0x100 {
        p.extend([b'K', v as u8]);
    } else if v < 0x1_0000 {
        p.push(b'M');
        p.extend((v as u16).to_le_bytes());
    } else {
        p.push(b'J');
        p.extend((v as i32).to_le_bytes());
    }
}

fn text(p: &mut Vec<u8>, s: &str) {
    p.push(b'X');
    p.extend((s.len() as u32).to_le_bytes());
    p.extend(s.as_bytes());
}

/// The pickle `torch.save(state_dict)` writes (protocol 2), for `tensors`.
fn state_dict_pickle(tensors: &[PtTensor<'_>]) -> Vec<u8> {
    let mut p = vec![0x80, 2];
    p.extend(b"ccollections\nOrderedDict\nq\x00)R(");
    for t in tensors {
        text(&mut p, t.name);
        p.extend(b"ctorch._utils\n_rebuild_tensor_v2\n((");
        text(&mut p, "storage");
        p.extend(format!("ctorch\n{}\n", t.class).as_bytes());
        text(&mut p, t.storage);
        text(&mut p, "cpu");
        int(&mut p, t.numel);
        p.extend(b"tQ");
        int(&mut p, t.offset);
        p.push(b'(');
        for &s in t.size {
            int(&mut p, s);
        }
        p.extend(b"t(");
        for &s in t.stride {
            int(&mut p, s);
        }
        p.extend(b"t\x89h\x00)RtR");
    }
    // SETITEMS, then the `_metadata` attribute through BUILD.
    p.extend(b"u}");
    text(&mut p, "_metadata");
    p.extend(b"h\x00)Rsb.");
    p
}

fn pt_zip(pkl: Option<&[u8]>, records: &[(&str, &[u8])], byteorder: Option<&str>) -> Vec<u8> {
    let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opt =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    if let Some(pkl) = pkl {
        w.start_file("archive/data.pkl", opt).unwrap();
        w.write_all(pkl).unwrap();
    }
    if let Some(b) = byteorder {
        w.start_file("archive/byteorder", opt).unwrap();
        w.write_all(b.as_bytes()).unwrap();
    }
    w.start_file("archive/.format_version", opt).unwrap();
    w.write_all(b"1").unwrap();
    for (k, bytes) in records {
        w.start_file(format!("archive/data/{k}"), opt).unwrap();
        w.write_all(bytes).unwrap();
    }
    w.finish().unwrap().into_inner()
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn tiny_pt() -> Vec<u8> {
    let storage = f32_bytes(&[0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    let idx: Vec<u8> = [7i64, -3].iter().flat_map(|x| x.to_le_bytes()).collect();
    let pkl = state_dict_pickle(&[
        // The 2x3 storage seen transposed: shape [3, 2], strides [1, 3].
        PtTensor {
            name: "t",
            storage: "0",
            class: "FloatStorage",
            numel: 6,
            offset: 0,
            size: &[3, 2],
            stride: &[1, 3],
        },
        // Every other element from offset 1, sharing the storage.
        PtTensor {
            name: "u",
            storage: "0",
            class: "FloatStorage",
            numel: 6,
            offset: 1,
            size: &[2],
            stride: &[2],
        },
        PtTensor {
            name: "i",
            storage: "1",
            class: "LongStorage",
            numel: 2,
            offset: 0,
            size: &[2],
            stride: &[1],
        },
    ]);
    pt_zip(Some(&pkl), &[("0", &storage), ("1", &idx)], Some("little"))
}

#[test]
fn strided_views_are_materialised_row_major() {
    let ck = from_bytes(&tiny_pt()).unwrap();
    let t = ck.get("t").unwrap();
    assert_eq!(t.shape, [3, 2]);
    assert_eq!(t.as_f32().unwrap(), [0.0, 3.0, 1.0, 4.0, 2.0, 5.0]);
    assert_eq!(ck.f32("u").unwrap(), [1.0, 3.0]);
    assert_eq!(ck.get("i").unwrap().as_i64().unwrap(), [7, -3]);
}

#[test]
fn big_endian_and_half_storages() {
    let be: Vec<u8> = [1.5f32, -2.0]
        .iter()
        .flat_map(|x| x.to_be_bytes())
        .collect();
    let half: Vec<u8> = [0x3c00u16, 0xc000]
        .iter()
        .flat_map(|x| x.to_be_bytes())
        .collect();
    let pkl = state_dict_pickle(&[
        PtTensor {
            name: "a",
            storage: "0",
            class: "FloatStorage",
            numel: 2,
            offset: 0,
            size: &[2],
            stride: &[1],
        },
        PtTensor {
            name: "h",
            storage: "1",
            class: "HalfStorage",
            numel: 2,
            offset: 0,
            size: &[1, 2],
            stride: &[2, 1],
        },
    ]);
    let ck = from_bytes(&pt_zip(
        Some(&pkl),
        &[("0", &be), ("1", &half)],
        Some("big"),
    ))
    .unwrap();
    assert_eq!(ck.f32("a").unwrap(), [1.5, -2.0]);
    assert_eq!(ck.f32("h").unwrap(), [1.0, -2.0]);
}

#[test]
fn unsupported_storage_type_names_the_tensor() {
    let pkl = state_dict_pickle(&[PtTensor {
        name: "w",
        storage: "0",
        class: "DoubleStorage",
        numel: 1,
        offset: 0,
        size: &[1],
        stride: &[1],
    }]);
    let e = from_bytes(&pt_zip(Some(&pkl), &[("0", &[0; 8])], None)).unwrap_err();
    assert!(matches!(e, ImportError::UnsupportedDtype { .. }), "{e}");
    assert!(e.to_string().contains("`w`"), "{e}");
}

#[test]
fn truncated_zip_is_an_error() {
    let good = tiny_pt();
    for cut in [0, 4, 30, good.len() / 2, good.len() - 1] {
        assert!(from_bytes(&good[..cut]).is_err(), "cut at {cut}");
    }
    let big = std::fs::read(reference("random_c24_rgbd", "weights.pt")).unwrap();
    let e = from_bytes(&big[..big.len() / 2]).unwrap_err();
    assert!(matches!(e, ImportError::Zip(_)), "{e}");
    assert!(e.to_string().contains("zip"), "{e}");
}

#[test]
fn zip_without_data_pkl() {
    let e = from_bytes(&pt_zip(None, &[("0", &[0; 4])], Some("little"))).unwrap_err();
    assert!(matches!(e, ImportError::MissingRecord(_)), "{e}");
    assert!(e.to_string().contains("data.pkl"), "{e}");
}

#[test]
fn storage_record_problems() {
    let pkl = state_dict_pickle(&[PtTensor {
        name: "w",
        storage: "0",
        class: "FloatStorage",
        numel: 4,
        offset: 0,
        size: &[4],
        stride: &[1],
    }]);
    // Record missing.
    let e = from_bytes(&pt_zip(Some(&pkl), &[], None)).unwrap_err();
    assert!(matches!(e, ImportError::MissingRecord(_)), "{e}");
    // Record shorter than the persistent id claims.
    let e = from_bytes(&pt_zip(Some(&pkl), &[("0", &[0; 12])], None)).unwrap_err();
    assert!(matches!(e, ImportError::BadTensor { .. }), "{e}");
    // View outside the storage.
    let pkl = state_dict_pickle(&[PtTensor {
        name: "w",
        storage: "0",
        class: "FloatStorage",
        numel: 4,
        offset: 2,
        size: &[2, 2],
        stride: &[2, 1],
    }]);
    let e = from_bytes(&pt_zip(Some(&pkl), &[("0", &[0; 16])], None)).unwrap_err();
    assert!(matches!(e, ImportError::BadTensor { .. }), "{e}");
    // A claimed huge storage is refused without allocating it.
    let pkl = state_dict_pickle(&[PtTensor {
        name: "w",
        storage: "0",
        class: "FloatStorage",
        numel: 0x7fff_ffff,
        offset: 0,
        size: &[0x7fff_ffff],
        stride: &[1],
    }]);
    let e = from_bytes(&pt_zip(Some(&pkl), &[("0", &[0; 16])], None)).unwrap_err();
    assert!(matches!(e, ImportError::BadTensor { .. }), "{e}");
}

#[test]
fn full_pickled_model_is_refused_with_advice() {
    // What `torch.save(net)` starts with: the network's class.
    let pkl = b"\x80\x02c__main__\nSwinTransformerSys\nq\x00)\x81q\x01}q\x02b.";
    let e = from_bytes(&pt_zip(Some(pkl), &[], Some("little"))).unwrap_err();
    assert!(matches!(e, ImportError::FullModel { .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("__main__.SwinTransformerSys"), "{msg}");
    assert!(msg.contains("torch.save(net.state_dict(), path)"), "{msg}");

    let pkl = b"\x80\x02ctorch.nn.modules.linear\nLinear\nq\x00.";
    let e = from_bytes(&pt_zip(Some(pkl), &[], None)).unwrap_err();
    assert!(matches!(e, ImportError::FullModel { .. }), "{e}");

    // Code execution gadgets are refused before anything is looked at.
    let pkl = b"\x80\x02cposix\nsystem\nX\x02\x00\x00\x00ls\x85R.";
    let e = from_bytes(&pt_zip(Some(pkl), &[], None)).unwrap_err();
    assert!(matches!(e, ImportError::DisallowedGlobal { .. }), "{e}");
}

#[test]
fn non_tensor_entries_are_refused() {
    // {'epoch': 3, 'state_dict': {}}
    let mut pkl = b"\x80\x02}(".to_vec();
    text(&mut pkl, "epoch");
    pkl.extend(b"K\x03");
    text(&mut pkl, "state_dict");
    pkl.extend(b"}u.");
    let e = from_bytes(&pt_zip(Some(&pkl), &[], None)).unwrap_err();
    assert!(matches!(e, ImportError::NotAStateDict(_)), "{e}");
    assert!(e.to_string().contains("training checkpoint"), "{e}");
}

#[test]
fn missing_file_names_the_path() {
    let e = checkpoint::load(std::path::Path::new("/nonexistent/w.pt")).unwrap_err();
    assert!(e.to_string().contains("/nonexistent/w.pt"), "{e}");
}

// ---------------------------------------------------------- hand-made safetensors

/// A complete, zero-valued checkpoint of the smallest family member (embed 8).
fn full_tensors(cfg: &ModelConfig) -> Vec<(String, Vec<usize>, Vec<u8>)> {
    expected_tensors(cfg)
        .into_iter()
        .map(|(n, s)| {
            let bytes = vec![0u8; 4 * s.iter().product::<usize>()];
            (n, s, bytes)
        })
        .collect()
}

fn safetensors_file(tensors: &[(String, Vec<usize>, Vec<u8>)]) -> Vec<u8> {
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .map(|(n, s, b)| {
            (
                n.clone(),
                TensorView::new(Dtype::F32, s.clone(), b).unwrap(),
            )
        })
        .collect();
    safetensors::serialize(views, &None).unwrap()
}

fn import(bytes: &[u8]) -> Result<(Checkpoint, ModelConfig), ImportError> {
    let ck = from_bytes(bytes)?;
    let cfg = infer_config(&ck)?;
    validate(&ck, &cfg)?;
    Ok((ck, cfg))
}

const SMALL: ModelConfig = ModelConfig::new(1, 8);

#[test]
fn complete_safetensors_validates() {
    let (_, cfg) = import(&safetensors_file(&full_tensors(&SMALL))).unwrap();
    assert_eq!(cfg, SMALL);
}

#[test]
fn safetensors_missing_key() {
    let mut t = full_tensors(&SMALL);
    t.retain(|(n, ..)| n != "layers.2.blocks.1.mlp.fc2.bias");
    let e = import(&safetensors_file(&t)).unwrap_err();
    assert!(matches!(e, ImportError::Missing { count: 1, .. }), "{e}");
    assert!(
        e.to_string().contains("layers.2.blocks.1.mlp.fc2.bias"),
        "{e}"
    );
}

#[test]
fn safetensors_extra_key() {
    let mut t = full_tensors(&SMALL);
    t.push(("head.fc.weight".into(), vec![2], vec![0; 8]));
    let e = import(&safetensors_file(&t)).unwrap_err();
    assert!(matches!(e, ImportError::Unexpected { count: 1, .. }), "{e}");
    assert!(e.to_string().contains("head.fc.weight"), "{e}");
}

#[test]
fn safetensors_wrong_shape() {
    let mut t = full_tensors(&SMALL);
    for (n, s, b) in &mut t {
        if n == "layers_up.1.blocks.0.attn.qkv.weight" {
            *s = vec![s[1], s[0]];
            assert_eq!(b.len(), 4 * s[0] * s[1]);
        }
    }
    let e = import(&safetensors_file(&t)).unwrap_err();
    assert!(matches!(e, ImportError::Shape { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("layers_up.1.blocks.0.attn.qkv.weight"),
        "{msg}"
    );
    assert!(
        msg.contains("[96, 32]") && msg.contains("[32, 96]"),
        "{msg}"
    );
}

#[test]
fn module_prefix_is_stripped() {
    let mut t = full_tensors(&SMALL);
    for (n, ..) in &mut t {
        *n = format!("module.{n}");
    }
    let (ck, cfg) = import(&safetensors_file(&t)).unwrap();
    assert_eq!(cfg, SMALL);
    assert!(ck.get("patch_embed.proj.weight").is_some());
}

#[test]
fn other_networks_are_named_as_such() {
    let t = vec![
        ("conv1.weight".to_string(), vec![4, 1, 3, 3], vec![0u8; 144]),
        ("encoder.0.bias".to_string(), vec![4], vec![0u8; 16]),
    ];
    let e = import(&safetensors_file(&t)).unwrap_err();
    assert!(matches!(e, ImportError::NotTfGrasp { .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("not a TF-Grasp SwinTransformerSys"), "{msg}");
    assert!(msg.contains("conv1.weight"), "{msg}");
    // validate() alone says the same.
    let ck = from_bytes(&safetensors_file(&t)).unwrap();
    let e = validate(&ck, &SMALL).unwrap_err();
    assert!(matches!(e, ImportError::NotTfGrasp { .. }), "{e}");
}

#[test]
fn contradicting_buffers_are_refused() {
    let mut ck = checkpoint::load(&reference("random_c24_rgbd", "weights.safetensors")).unwrap();
    let cfg = infer_config(&ck).unwrap();
    let name = "layers.1.blocks.1.attn_mask";
    if let TensorData::F32(v) = &mut ck.tensors.get_mut(name).unwrap().data {
        let i = v.iter().position(|&x| x == -100.0).unwrap();
        v[i] = 0.0;
    }
    let e = validate(&ck, &cfg).unwrap_err();
    assert!(matches!(e, ImportError::BufferMismatch { .. }), "{e}");
    assert!(e.to_string().contains(name), "{e}");

    let mut ck = checkpoint::load(&reference("random_c24_rgbd", "weights.safetensors")).unwrap();
    let name = "layers_up.2.blocks.0.attn.relative_position_index";
    if let TensorData::I64(v) = &mut ck.tensors.get_mut(name).unwrap().data {
        v.swap(0, 1);
    }
    let e = validate(&ck, &cfg).unwrap_err();
    assert!(matches!(e, ImportError::BufferMismatch { .. }), "{e}");

    // A mask on the unshifted 7x7 stage is not part of the architecture.
    let mut ck = checkpoint::load(&reference("random_c24_rgbd", "weights.safetensors")).unwrap();
    let m = ck.tensors["layers.2.blocks.1.attn_mask"].clone();
    ck.tensors.insert("layers.3.blocks.1.attn_mask".into(), m);
    let e = validate(&ck, &cfg).unwrap_err();
    assert!(matches!(e, ImportError::Unexpected { .. }), "{e}");

    // Without any buffer the checkpoint still validates.
    let mut ck = checkpoint::load(&reference("random_c24_rgbd", "weights.safetensors")).unwrap();
    ck.tensors
        .retain(|k, _| !k.ends_with("attn_mask") && !k.ends_with("relative_position_index"));
    validate(&ck, &cfg).unwrap();
}

#[test]
fn architecture_outside_the_family_is_refused() {
    // embed 20 is not a multiple of 8: inferred, then refused by validate().
    let cfg = ModelConfig::new(1, 20);
    let e = import(&safetensors_file(&full_tensors(&cfg))).unwrap_err();
    assert!(matches!(e, ImportError::Config { .. }), "{e}");
    assert!(e.to_string().contains("embed_dim 20"), "{e}");
}

/// Writes the fuzz seeds (run with `--ignored` to refresh them).
#[test]
#[ignore]
fn write_fuzz_seeds() {
    let root = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../fuzz/corpus"));
    let pt = root.join("pt_reader");
    let st = root.join("safetensors_reader");
    std::fs::create_dir_all(&pt).unwrap();
    std::fs::create_dir_all(&st).unwrap();
    std::fs::write(pt.join("seed-strided"), tiny_pt()).unwrap();
    let half: Vec<u8> = [0x3c00u16, 0xc000]
        .iter()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    let pkl = state_dict_pickle(&[PtTensor {
        name: "layers.0.blocks.0.norm1.weight",
        storage: "0",
        class: "HalfStorage",
        numel: 2,
        offset: 0,
        size: &[2],
        stride: &[1],
    }]);
    std::fs::write(
        pt.join("seed-half"),
        pt_zip(Some(&pkl), &[("0", &half)], Some("little")),
    )
    .unwrap();
    let f: Vec<u8> = f32_bytes(&[1.0, 2.0, 3.0, 4.0]);
    let t = vec![
        (
            "patch_embed.proj.weight".to_string(),
            vec![1, 1, 2, 2],
            f.clone(),
        ),
        ("norm.bias".to_string(), vec![4], f),
    ];
    let bytes = safetensors_file(&t);
    std::fs::write(st.join("seed-small"), &bytes).unwrap();
    std::fs::write(pt.join("seed-safetensors"), &bytes).unwrap();
}

/// A state dict pickled by CPython itself with protocol 4 (FRAME,
/// SHORT_BINUNICODE, STACK_GLOBAL, MEMOIZE, NEWTRUE), one value wrapped in
/// `_rebuild_parameter`, every key under `module.`, in a deflated zip.
/// Produced with stand-in `torch` modules (`_rebuild_tensor_v2`,
/// `_rebuild_parameter`, `FloatStorage`) and a persistent_id hook; storage
/// `0` holds 0..6 as f32. It doubles as a fuzz seed.
#[test]
fn cpython_protocol4_deflated_parameters() {
    let bytes = include_bytes!("../../fuzz/corpus/pt_reader/seed-proto4-deflate");
    let ck = from_bytes(bytes).unwrap();
    assert_eq!(
        ck.tensors.keys().collect::<Vec<_>>(),
        ["big", "p", "t"],
        "module. prefix stripped"
    );
    assert_eq!(ck.f32("t").unwrap(), [0.0, 3.0, 1.0, 4.0, 2.0, 5.0]);
    assert_eq!(ck.get("t").unwrap().shape, [3, 2]);
    assert_eq!(ck.f32("p").unwrap(), [2.0, 3.0, 4.0, 5.0]);
    assert_eq!(ck.f32("big").unwrap(), [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
}

// ------------------------------------------------------------ marker buffers

/// A marker buffer (`[1]`, f32): `TFGrasp(shuffle=True)`'s [`SHUFFLE_KEY`], or the
/// [`TABLE_KEY`] `train.py --input table` exports.
fn marker(key: &str, value: f32) -> (String, Vec<usize>, Vec<u8>) {
    (key.to_string(), vec![1], f32_bytes(&[value]))
}

#[test]
fn markers_in_safetensors_select_the_layout_and_the_depth_norm() {
    let shuffle = SMALL.with_expand_layout(ExpandLayout::PixelShuffle);
    let table = SMALL.with_depth_norm(DepthNorm::TableSurface);
    let both = shuffle.with_depth_norm(DepthNorm::TableSurface);
    for (keys, want) in [
        (&[SHUFFLE_KEY][..], shuffle),
        (&[TABLE_KEY][..], table),
        (&[SHUFFLE_KEY, TABLE_KEY][..], both),
    ] {
        let mut t = full_tensors(&SMALL);
        t.extend(keys.iter().map(|k| marker(k, 1.0)));
        let (_, cfg) = import(&safetensors_file(&t)).unwrap();
        assert_eq!(cfg, want, "{keys:?}");
    }

    for key in [SHUFFLE_KEY, TABLE_KEY] {
        // A marker of another value or shape is refused, naming it.
        let mut t = full_tensors(&SMALL);
        t.push(marker(key, 0.0));
        let e = import(&safetensors_file(&t)).unwrap_err();
        assert!(matches!(e, ImportError::BufferMismatch { .. }), "{e}");
        assert!(e.to_string().contains(key), "{e}");
        let mut t = full_tensors(&SMALL);
        t.push((key.to_string(), vec![2], f32_bytes(&[1.0, 1.0])));
        let e = import(&safetensors_file(&t)).unwrap_err();
        assert!(matches!(e, ImportError::Shape { .. }), "{e}");
        assert!(e.to_string().contains(key), "{e}");

        // Validating an unmarked configuration against a marked checkpoint
        // names the marker as a tensor the network does not have.
        let mut t = full_tensors(&SMALL);
        t.push(marker(key, 1.0));
        let ck = from_bytes(&safetensors_file(&t)).unwrap();
        let e = validate(&ck, &SMALL).unwrap_err();
        assert!(matches!(e, ImportError::Unexpected { count: 1, .. }), "{e}");
    }
}

/// A complete `.pt` state dict of `tensors`, each in its own contiguous storage,
/// as `torch.save(net.state_dict())` writes it.
fn full_pt(tensors: &[(String, Vec<usize>, Vec<u8>)]) -> Vec<u8> {
    let keys: Vec<String> = (0..tensors.len()).map(|i| i.to_string()).collect();
    let sizes: Vec<Vec<u64>> = tensors
        .iter()
        .map(|(_, s, _)| s.iter().map(|&d| d as u64).collect())
        .collect();
    let strides: Vec<Vec<u64>> = sizes
        .iter()
        .map(|s| (0..s.len()).map(|i| s[i + 1..].iter().product()).collect())
        .collect();
    let records: Vec<PtTensor<'_>> = tensors
        .iter()
        .enumerate()
        .map(|(i, (name, ..))| PtTensor {
            name,
            storage: &keys[i],
            class: "FloatStorage",
            numel: sizes[i].iter().product(),
            offset: 0,
            size: &sizes[i],
            stride: &strides[i],
        })
        .collect();
    let pkl = state_dict_pickle(&records);
    let data: Vec<(&str, &[u8])> = tensors
        .iter()
        .enumerate()
        .map(|(i, (_, _, b))| (keys[i].as_str(), b.as_slice()))
        .collect();
    pt_zip(Some(&pkl), &data, Some("little"))
}

#[test]
fn markers_in_pt_select_the_layout_and_the_depth_norm() {
    let mut t = full_tensors(&SMALL);
    let (_, cfg) = import(&full_pt(&t)).unwrap();
    assert_eq!(cfg.expand_layout, ExpandLayout::Reference);
    assert_eq!(cfg.depth_norm, DepthNorm::Mean);
    t.push(marker(SHUFFLE_KEY, 1.0));
    t.push(marker(TABLE_KEY, 1.0));
    let (ck, cfg) = import(&full_pt(&t)).unwrap();
    let want = SMALL
        .with_expand_layout(ExpandLayout::PixelShuffle)
        .with_depth_norm(DepthNorm::TableSurface);
    assert_eq!(cfg, want);
    assert_eq!(ck.f32(SHUFFLE_KEY), Some(&[1.0f32][..]));
    assert_eq!(ck.f32(TABLE_KEY), Some(&[1.0f32][..]));
}
