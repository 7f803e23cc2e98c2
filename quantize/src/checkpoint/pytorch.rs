//! PyTorch state dicts as `torch.save(net.state_dict(), path)` writes them.
//!
//! # Layout
//!
//! Since torch 1.6 the file is a zip archive (entries stored, 64-byte aligned)
//! with one top directory `<name>/` holding `data.pkl` (the pickled dict),
//! `data/<key>` (the raw bytes of each storage), `byteorder` (`little` or
//! `big`; absent in old files, meaning little), `.format_version` / `version`
//! and `.storage_alignment`. Deflated entries are read too, in case a tool
//! re-zipped the file.
//!
//! # The pickle subset
//!
//! `data.pkl` is an ordinary pickle (protocol 2 by default) whose persistent
//! ids name storages. `torch.save` of a state dict produces an `OrderedDict`
//! of tensors, each rebuilt by `torch._utils._rebuild_tensor_v2(storage,
//! storage_offset, size, stride, requires_grad, backward_hooks[, metadata])`,
//! with the dict's `_metadata` attribute attached by `BUILD`. That needs only
//! these opcodes, which is all the interpreter implements:
//!
//! | group | opcodes |
//! |---|---|
//! | framing | `PROTO`, `FRAME` (ignored), `STOP` |
//! | containers | `EMPTY_DICT`, `EMPTY_LIST`, `EMPTY_TUPLE`, `MARK`, `TUPLE`, `TUPLE1`, `TUPLE2`, `TUPLE3`, `SETITEM`, `SETITEMS`, `APPEND`, `APPENDS` |
//! | scalars | `BININT`, `BININT1`, `BININT2`, `LONG1` (up to 64 bits), `BINFLOAT`, `NEWTRUE`, `NEWFALSE`, `NONE`, `BINUNICODE`, `SHORT_BINUNICODE` |
//! | memo | `BINPUT`, `LONG_BINPUT`, `MEMOIZE`, `BINGET`, `LONG_BINGET` |
//! | objects | `GLOBAL`, `STACK_GLOBAL`, `REDUCE`, `BUILD`, `BINPERSID` |
//!
//! The reference files (torch 2, protocol 2) use `PROTO GLOBAL BINPUT
//! LONG_BINPUT EMPTY_TUPLE REDUCE MARK BINUNICODE BININT BININT1 BININT2 TUPLE
//! TUPLE1 TUPLE2 TUPLE3 BINPERSID NEWFALSE BINGET LONG_BINGET EMPTY_DICT
//! SETITEM SETITEMS BUILD STOP`; the others are what protocol 4 or a
//! parameter-valued dict (`_rebuild_parameter`) would add. Anything else is an
//! error naming the opcode and its offset.
//!
//! Globals are a whitelist, resolved to tags and never imported:
//! `collections.OrderedDict` (called with no arguments: an empty dict),
//! `torch._utils._rebuild_tensor_v2` and `torch._utils._rebuild_parameter`
//! (describe a strided view of a storage), and the storage classes
//! `torch.<T>Storage` (only as the type in a persistent id; `FloatStorage`,
//! `LongStorage`, `HalfStorage` and `BFloat16Storage` are converted, other
//! types are reported per tensor). `BUILD` is accepted only on a dict (the
//! `_metadata` attribute, dropped). A class of user code or of `torch.nn`
//! (`__main__.SwinTransformerSys`, `models.swin_transformer...`,
//! `torch.nn.modules...`) means a whole pickled model, `torch.save(net)`: the
//! error says to save `net.state_dict()` instead. Any other global is refused
//! as well.
//!
//! # Tensors
//!
//! Each tensor is materialised contiguous and row-major from its storage,
//! honouring storage offset and strides (negative strides are refused). The
//! storage record must hold exactly `numel * element size` bytes as the
//! persistent id claims, the view must lie inside it, and a view may not have
//! more elements than its storage (no stride-0 expansions): the output is never
//! larger than the data in the file (tensors sharing one storage are allowed, up
//! to four times the total storage size in all). f16 and bf16 storages are
//! widened to f32 exactly; big-endian files are byte-swapped.

use std::collections::{BTreeMap, HashMap};
use std::io::{Cursor, Read};
use std::rc::Rc;

use super::pickle::{unpickle, Obj, StorageDtype, StorageRef, TensorRef, Value};
use super::{Checkpoint, ImportError, Tensor, TensorData};

type Archive<'a> = zip::ZipArchive<Cursor<&'a [u8]>>;

fn zip_err(e: zip::result::ZipError) -> ImportError {
    match e {
        zip::result::ZipError::Io(e) => ImportError::Zip(format!("i/o error: {e}")),
        e => ImportError::Zip(e.to_string()),
    }
}

/// Reads a whole entry, refusing more than `limit` bytes.
fn read_entry(zip: &mut Archive<'_>, name: &str, limit: u64) -> Result<Vec<u8>, ImportError> {
    let mut f = zip.by_name(name).map_err(zip_err)?;
    if f.size() > limit {
        return Err(ImportError::Zip(format!(
            "entry `{name}` claims {} bytes, more than the {limit} expected",
            f.size()
        )));
    }
    let mut out = Vec::with_capacity(f.size().min(limit) as usize);
    (&mut f)
        .take(limit.saturating_add(1))
        .read_to_end(&mut out)
        .map_err(|e| ImportError::Zip(format!("reading `{name}`: {e}")))?;
    if out.len() as u64 > limit {
        return Err(ImportError::Zip(format!(
            "entry `{name}` holds more than the {limit} bytes expected"
        )));
    }
    Ok(out)
}

/// Finds the archive's top directory: the `X` of `X/data.pkl`.
fn find_prefix(zip: &Archive<'_>) -> Result<String, ImportError> {
    let mut names: Vec<&str> = zip.file_names().collect();
    names.sort_unstable();
    if let Some(p) = names
        .iter()
        .filter_map(|n| n.strip_suffix("/data.pkl"))
        .find(|p| !p.is_empty() && !p.contains('/'))
    {
        return Ok(p.to_string());
    }
    if names
        .iter()
        .any(|n| n.ends_with("/constants.pkl") || n.contains("/code/"))
    {
        return Err(ImportError::TorchScript);
    }
    let shown: Vec<&str> = names.iter().take(5).copied().collect();
    Err(ImportError::MissingRecord(format!(
        "the zip archive has no `<name>/data.pkl` (entries: {}{})",
        if shown.is_empty() {
            "none".to_string()
        } else {
            shown.join(", ")
        },
        if names.len() > shown.len() {
            ", ..."
        } else {
            ""
        }
    )))
}

/// Whether storages are big-endian, from the `byteorder` record.
fn big_endian(zip: &mut Archive<'_>, prefix: &str) -> Result<bool, ImportError> {
    let name = format!("{prefix}/byteorder");
    if zip.index_for_name(&name).is_none() {
        return Ok(false); // torch < 1.10 wrote no record and only little-endian
    }
    let b = read_entry(zip, &name, 16)?;
    match b.as_slice() {
        b"little" => Ok(false),
        b"big" => Ok(true),
        other => Err(ImportError::MissingRecord(format!(
            "`{name}` says {:?}, expected `little` or `big`",
            String::from_utf8_lossy(other)
        ))),
    }
}

/// Decoded elements of one storage.
enum Elems {
    F32(Vec<f32>),
    I64(Vec<i64>),
}

fn decode(bytes: &[u8], dtype: &StorageDtype, big: bool) -> Option<Elems> {
    fn arr<const N: usize>(c: &[u8], big: bool) -> [u8; N] {
        let mut a = [0u8; N];
        a.copy_from_slice(c);
        if big {
            a.reverse();
        }
        a
    }
    Some(match dtype {
        StorageDtype::F32 => Elems::F32(
            bytes
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(arr(c, big)))
                .collect(),
        ),
        StorageDtype::F16 => Elems::F32(
            bytes
                .chunks_exact(2)
                .map(|c| f16_to_f32(u16::from_le_bytes(arr(c, big))))
                .collect(),
        ),
        StorageDtype::BF16 => Elems::F32(
            bytes
                .chunks_exact(2)
                .map(|c| f32::from_bits(u32::from(u16::from_le_bytes(arr(c, big))) << 16))
                .collect(),
        ),
        StorageDtype::I64 => Elems::I64(
            bytes
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes(arr(c, big)))
                .collect(),
        ),
        StorageDtype::Other(_) => return None,
    })
}

/// IEEE half to single, exact (subnormals, infinities and NaN included).
pub(crate) fn f16_to_f32(h: u16) -> f32 {
    let sign = u32::from(h >> 15) << 31;
    let exp = u32::from((h >> 10) & 0x1f);
    let man = u32::from(h & 0x3ff);
    let bits = match (exp, man) {
        (0, 0) => sign,
        (0, m) => {
            // Subnormal: value m * 2^-24, exact in f32.
            let v = m as f32 * (1.0 / 16_777_216.0);
            return if sign != 0 { -v } else { v };
        }
        (0x1f, m) => sign | 0x7f80_0000 | (m << 13),
        (e, m) => sign | ((e + 127 - 15) << 23) | (m << 13),
    };
    f32::from_bits(bits)
}

/// Copies a strided view into a contiguous row-major vector. The caller has
/// checked that every index lies inside `src`.
fn gather<T: Copy>(src: &[T], offset: usize, size: &[usize], stride: &[usize]) -> Vec<T> {
    let numel: usize = size.iter().product();
    if numel == 0 {
        return Vec::new();
    }
    let contiguous = {
        let mut expect = 1usize;
        let mut ok = true;
        for (&n, &s) in size.iter().zip(stride).rev() {
            if n > 1 && s != expect {
                ok = false;
            }
            expect = expect.saturating_mul(n);
        }
        ok
    };
    if contiguous {
        return src[offset..offset + numel].to_vec();
    }
    let mut out = Vec::with_capacity(numel);
    let mut idx = vec![0usize; size.len()];
    let mut at = offset;
    for _ in 0..numel {
        out.push(src[at]);
        // Odometer over the dims, innermost fastest.
        for d in (0..size.len()).rev() {
            idx[d] += 1;
            at = at.wrapping_add(stride[d]);
            if idx[d] < size[d] {
                break;
            }
            at = at.wrapping_sub(stride[d].wrapping_mul(size[d]));
            idx[d] = 0;
        }
    }
    out
}

/// Checks a view against its storage; returns (offset, size, stride, numel).
fn check_view(
    name: &str,
    t: &TensorRef,
    storage_len: usize,
) -> Result<(usize, Vec<usize>, Vec<usize>), ImportError> {
    let bad = |msg: String| ImportError::BadTensor {
        name: name.to_string(),
        msg,
    };
    if t.size.len() != t.stride.len() {
        return Err(bad(format!(
            "{} sizes but {} strides",
            t.size.len(),
            t.stride.len()
        )));
    }
    if t.size.len() > 16 {
        return Err(bad(format!("{} dimensions", t.size.len())));
    }
    let to_usize = |v: i64, what: &str| {
        usize::try_from(v).map_err(|_| bad(format!("negative {what} {v} is not supported")))
    };
    let offset = to_usize(t.offset, "storage offset")?;
    let size = t
        .size
        .iter()
        .map(|&v| to_usize(v, "size"))
        .collect::<Result<Vec<_>, _>>()?;
    let stride = t
        .stride
        .iter()
        .map(|&v| to_usize(v, "stride"))
        .collect::<Result<Vec<_>, _>>()?;
    let numel = size
        .iter()
        .try_fold(1usize, |a, &n| a.checked_mul(n))
        .ok_or_else(|| bad(format!("shape {size:?} overflows")))?;
    if numel == 0 {
        return Ok((offset, size, stride));
    }
    let mut last = offset;
    for (&n, &s) in size.iter().zip(&stride) {
        last = (n - 1)
            .checked_mul(s)
            .and_then(|x| x.checked_add(last))
            .ok_or_else(|| bad("strides overflow".to_string()))?;
    }
    if last >= storage_len {
        return Err(bad(format!(
            "view (offset {offset}, shape {size:?}, strides {stride:?}) reaches element {last} \
             of a storage of {storage_len}"
        )));
    }
    if numel > storage_len {
        return Err(bad(format!(
            "view of shape {size:?} has more elements than its storage ({storage_len}): an \
             expanded (stride 0) tensor; save `.contiguous()` copies"
        )));
    }
    Ok((offset, size, stride))
}

/// Turns the unpickled root into `(name, tensor description)` pairs.
fn state_dict_entries(
    root: &Value,
    objs: &[Obj],
) -> Result<BTreeMap<String, Rc<TensorRef>>, ImportError> {
    let Value::Dict(d) = root else {
        return Err(ImportError::NotAStateDict(format!(
            "data.pkl holds {}, expected a dict of tensors",
            root.kind()
        )));
    };
    let Some(Obj::Dict(entries)) = objs.get(*d) else {
        return Err(ImportError::NotAStateDict("dangling dict".into()));
    };
    let mut out = BTreeMap::new();
    for (k, v) in entries {
        let Value::Str(k) = k else {
            return Err(ImportError::NotAStateDict(format!(
                "a key is {}, state dict keys are strings",
                k.kind()
            )));
        };
        match v {
            Value::Tensor(t) => {
                out.insert(k.to_string(), t.clone());
            }
            other => {
                let nested = entries.iter().any(|(k, v)| {
                    matches!(k, Value::Str(s) if matches!(&**s, "state_dict" | "model" | "net"))
                        && matches!(v, Value::Dict(_))
                });
                let hint = if nested {
                    "; this looks like a training checkpoint: save its `state_dict` / `model` \
                     entry alone"
                } else {
                    ""
                };
                return Err(ImportError::NotAStateDict(format!(
                    "entry `{k}` is {}, not a tensor{hint}",
                    other.kind()
                )));
            }
        }
    }
    Ok(out)
}

/// Reads a PyTorch zip checkpoint from memory.
pub fn read(bytes: &[u8]) -> Result<Checkpoint, ImportError> {
    let mut zip = zip::ZipArchive::new(Cursor::new(bytes)).map_err(zip_err)?;
    let prefix = find_prefix(&zip)?;
    let big = big_endian(&mut zip, &prefix)?;
    // The pickle cannot be larger than the file (deflate aside, bounded below).
    let pkl = read_entry(
        &mut zip,
        &format!("{prefix}/data.pkl"),
        (bytes.len() as u64).saturating_mul(8),
    )?;
    let un = unpickle(&pkl)?;
    let entries = state_dict_entries(&un.root, &un.objs)?;

    // Load each storage once, checking it against the persistent id.
    let mut storages: HashMap<Rc<str>, (Rc<StorageRef>, Elems)> = HashMap::new();
    let mut total_storage = 0usize;
    for (name, t) in &entries {
        let s = &t.storage;
        if let Some((seen, _)) = storages.get(&s.key) {
            if seen.dtype != s.dtype || seen.numel != s.numel {
                return Err(ImportError::BadTensor {
                    name: name.clone(),
                    msg: format!("storage `{}` is declared twice, differently", s.key),
                });
            }
            continue;
        }
        let Some(elem) = s.dtype.elem_size() else {
            return Err(ImportError::UnsupportedDtype {
                name: name.clone(),
                dtype: s.dtype.name(),
            });
        };
        let record = format!("{prefix}/data/{}", s.key);
        let want = u64::try_from(s.numel)
            .ok()
            .and_then(|n| n.checked_mul(elem as u64))
            .ok_or_else(|| ImportError::BadTensor {
                name: name.clone(),
                msg: format!("storage `{}` claims {} elements", s.key, s.numel),
            })?;
        match zip.index_for_name(&record) {
            None => {
                return Err(ImportError::MissingRecord(format!(
                    "storage record `{record}` of tensor `{name}` is absent (truncated file?)"
                )))
            }
            Some(i) => {
                let have = zip.by_index(i).map_err(zip_err)?.size();
                if have != want {
                    return Err(ImportError::BadTensor {
                        name: name.clone(),
                        msg: format!(
                            "storage `{}` should hold {} {} elements ({want} bytes), the record \
                             has {have} bytes",
                            s.key,
                            s.numel,
                            s.dtype.name()
                        ),
                    });
                }
            }
        }
        let raw = read_entry(&mut zip, &record, want)?;
        if raw.len() as u64 != want {
            return Err(ImportError::BadTensor {
                name: name.clone(),
                msg: format!(
                    "storage `{}`: record holds {} bytes, expected {want}",
                    s.key,
                    raw.len()
                ),
            });
        }
        let Some(elems) = decode(&raw, &s.dtype, big) else {
            return Err(ImportError::UnsupportedDtype {
                name: name.clone(),
                dtype: s.dtype.name(),
            });
        };
        total_storage = total_storage.saturating_add(s.numel as usize);
        storages.insert(s.key.clone(), (s.clone(), elems));
    }

    let budget = total_storage.saturating_mul(4).max(1 << 16);
    let mut produced = 0usize;
    let mut ck = Checkpoint::default();
    for (name, t) in entries {
        let Some((_, elems)) = storages.get(&t.storage.key) else {
            return Err(ImportError::BadTensor {
                name,
                msg: "storage not loaded".into(),
            });
        };
        let len = match elems {
            Elems::F32(v) => v.len(),
            Elems::I64(v) => v.len(),
        };
        let (offset, size, stride) = check_view(&name, &t, len)?;
        let numel: usize = size.iter().product();
        produced = produced.saturating_add(numel);
        if produced > budget {
            return Err(ImportError::BadTensor {
                name,
                msg: format!(
                    "the views add up to more than {budget} elements from {total_storage} \
                     stored: too many aliasing views"
                ),
            });
        }
        let data = match elems {
            Elems::F32(v) => TensorData::F32(gather(v, offset, &size, &stride)),
            Elems::I64(v) => TensorData::I64(gather(v, offset, &size, &stride)),
        };
        ck.tensors.insert(name, Tensor { shape: size, data });
    }
    Ok(ck)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn half_conversion() {
        for (h, f) in [
            (0x0000u16, 0.0f32),
            (0x3c00, 1.0),
            (0xc000, -2.0),
            (0x7bff, 65504.0),
            (0x0001, 5.960_464_5e-8),
            (0x03ff, 6.097_555e-5),
            (0x3555, 0.333_251_95),
        ] {
            assert_eq!(f16_to_f32(h), f, "{h:04x}");
        }
        assert_eq!(f16_to_f32(0x8000).to_bits(), 0x8000_0000);
        assert!(f16_to_f32(0x7c00).is_infinite());
        assert!(f16_to_f32(0x7e00).is_nan());
    }

    #[test]
    fn gather_strided() {
        let src: Vec<i32> = (0..12).collect();
        // 3x4 row-major, transposed view 4x3.
        assert_eq!(
            gather(&src, 0, &[4, 3], &[1, 4]),
            [0, 4, 8, 1, 5, 9, 2, 6, 10, 3, 7, 11]
        );
        // Offset and step.
        assert_eq!(gather(&src, 1, &[2, 2], &[6, 2]), [1, 3, 7, 9]);
        // Contiguous fast path with offset; size-1 dims with odd strides.
        assert_eq!(gather(&src, 2, &[1, 3], &[99, 1]), [2, 3, 4]);
        assert_eq!(gather(&src, 5, &[], &[]), [5]);
        assert!(gather(&src, 0, &[0, 3], &[3, 1]).is_empty());
    }

    #[test]
    fn views_are_bounded() {
        let st = Rc::new(StorageRef {
            dtype: StorageDtype::F32,
            key: "0".into(),
            numel: 6,
        });
        let view = |offset, size: &[i64], stride: &[i64]| TensorRef {
            storage: st.clone(),
            offset,
            size: size.to_vec(),
            stride: stride.to_vec(),
        };
        assert!(check_view("t", &view(0, &[2, 3], &[3, 1]), 6).is_ok());
        assert!(check_view("t", &view(1, &[2, 3], &[3, 1]), 6).is_err());
        assert!(check_view("t", &view(0, &[100, 3], &[0, 1]), 6).is_err());
        assert!(check_view("t", &view(-1, &[1], &[1]), 6).is_err());
        assert!(check_view("t", &view(0, &[2], &[-1]), 6).is_err());
        assert!(check_view("t", &view(0, &[2, 3], &[3]), 6).is_err());
        assert!(check_view("t", &view(0, &[i64::MAX, 2], &[1, 1]), 6).is_err());
        assert!(check_view("t", &view(7, &[0], &[1]), 6).is_ok());
    }
}
