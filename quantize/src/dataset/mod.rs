//! Cornell and Jacquard samples, loaded exactly as the reference's loaders load them
//! (see `shared/reference/README.md`): network input in the 224x224 frame and the
//! ground-truth rectangles in the same frame.
//!
//! ```no_run
//! use tfgrasp_quantize::dataset::{list_samples, load_sample, DatasetSpec};
//! let spec: DatasetSpec = "cornell:/data/cornell".parse().unwrap();
//! for s in list_samples(&spec).unwrap() {
//!     let sample = load_sample(&s, 1, tfgrasp_core::DepthNorm::Mean).unwrap();
//!     assert_eq!(sample.input.len(), 224 * 224);
//! }
//! ```

pub mod cornell;
pub mod jacquard;
pub mod resize;

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use anyhow::{bail, Context, Result};
use tfgrasp_core::DepthNorm;

use crate::metric::Rect;

/// Which dataset a directory holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DatasetKind {
    /// Cornell: `pcdXXXXcpos.txt`, `pcdXXXXd.tiff`, `pcdXXXXr.png`, 640x480.
    Cornell,
    /// Jacquard: `<n>_<object>_grasps.txt`, `_perfect_depth.tiff`, `_RGB.png`, 1024x1024.
    Jacquard,
}

/// A dataset on disk, as given on a command line: `cornell:DIR` or `jacquard:DIR`.
///
/// `DIR` is searched for annotation files in itself and one or two levels below
/// (Cornell keeps `01/`, `02/`, ...; Jacquard keeps one folder per object).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DatasetSpec {
    /// A Cornell directory.
    Cornell(PathBuf),
    /// A Jacquard directory.
    Jacquard(PathBuf),
}

impl DatasetSpec {
    /// The dataset's kind.
    pub fn kind(&self) -> DatasetKind {
        match self {
            Self::Cornell(_) => DatasetKind::Cornell,
            Self::Jacquard(_) => DatasetKind::Jacquard,
        }
    }

    /// The directory searched for samples.
    pub fn dir(&self) -> &Path {
        match self {
            Self::Cornell(p) | Self::Jacquard(p) => p,
        }
    }
}

impl FromStr for DatasetSpec {
    type Err = anyhow::Error;

    fn from_str(s: &str) -> Result<Self> {
        let (kind, dir) = s
            .split_once(':')
            .with_context(|| format!("dataset `{s}`: expected `cornell:DIR` or `jacquard:DIR`"))?;
        if dir.is_empty() {
            bail!("dataset `{s}`: the directory after `{kind}:` is empty");
        }
        match kind.to_ascii_lowercase().as_str() {
            "cornell" => Ok(Self::Cornell(PathBuf::from(dir))),
            "jacquard" => Ok(Self::Jacquard(PathBuf::from(dir))),
            other => {
                bail!("dataset `{s}`: unknown kind `{other}` (expected `cornell` or `jacquard`)")
            }
        }
    }
}

impl fmt::Display for DatasetSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Cornell(p) => write!(f, "cornell:{}", p.display()),
            Self::Jacquard(p) => write!(f, "jacquard:{}", p.display()),
        }
    }
}

/// A sample found on disk: its id and the files it is made of (which need not all
/// exist: a depth-only dataset has no RGB file).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SampleRef {
    /// Dataset the sample belongs to.
    pub kind: DatasetKind,
    /// File stem: `pcd0100`, `0_1a9fa4c269cfcc1b738e43095496b061`.
    pub id: String,
    /// Grasp annotations (`pcdXXXXcpos.txt`, `*_grasps.txt`).
    pub annotations: PathBuf,
    /// Depth image (`pcdXXXXd.tiff`, `*_perfect_depth.tiff`).
    pub depth: PathBuf,
    /// Colour image (`pcdXXXXr.png`, `*_RGB.png`).
    pub rgb: PathBuf,
}

/// A loaded sample in the network frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// File stem, as in [`SampleRef::id`].
    pub id: String,
    /// `in_chans x 224 x 224`, channel-first, normalised as the reference normalises
    /// (RGB-D channels are depth, r, g, b).
    pub input: Vec<f32>,
    /// Ground-truth rectangles, corners `(row, col)` in the 224x224 frame.
    pub ground_truth: Vec<Rect>,
    /// `(top, left)` of the 224x224 window in the frame (Cornell); `None` when the whole
    /// image is resized instead (Jacquard).
    pub crop: Option<(usize, usize)>,
}

/// A sample's ground-truth rectangles and, for Cornell, the crop `(top, left)`.
pub type GroundTruth = (Vec<Rect>, Option<(usize, usize)>);

/// Why an annotation file could not be parsed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum AnnotationErrorKind {
    /// A line has the wrong number of fields.
    FieldCount {
        /// Fields a line must have.
        expected: usize,
        /// Fields this line has.
        found: usize,
    },
    /// A field is not a number (the first 40 characters of it).
    NotANumber(String),
    /// A field is infinite (or NaN where NaN is not allowed).
    NotFinite(String),
    /// An empty line before the end of the file.
    EmptyLine,
    /// The file ends inside a rectangle (Cornell: four lines per rectangle).
    IncompleteRectangle {
        /// Points of the last rectangle that were present.
        points: usize,
    },
}

/// An annotation parse error, with its 1-based line number.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AnnotationError {
    /// 1-based line where the problem is.
    pub line: usize,
    /// What is wrong there.
    pub kind: AnnotationErrorKind,
}

impl fmt::Display for AnnotationError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "line {}: ", self.line)?;
        match &self.kind {
            AnnotationErrorKind::FieldCount { expected, found } => {
                write!(f, "{found} fields, expected {expected}")
            }
            AnnotationErrorKind::NotANumber(s) => write!(f, "`{s}` is not a number"),
            AnnotationErrorKind::NotFinite(s) => write!(f, "`{s}` is not a finite number"),
            AnnotationErrorKind::EmptyLine => write!(f, "empty line inside the file"),
            AnnotationErrorKind::IncompleteRectangle { points } => write!(
                f,
                "the file ends inside a rectangle ({points} of its 4 points present)"
            ),
        }
    }
}

impl std::error::Error for AnnotationError {}

fn annotation_id(kind: DatasetKind, name: &str) -> Option<&str> {
    match kind {
        DatasetKind::Cornell => {
            let id = name.strip_suffix("cpos.txt")?;
            let digits = id.strip_prefix("pcd")?;
            (!digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit())).then_some(id)
        }
        DatasetKind::Jacquard => name.strip_suffix("_grasps.txt").filter(|id| !id.is_empty()),
    }
}

fn sample_ref(kind: DatasetKind, dir: &Path, id: &str, annotations: PathBuf) -> SampleRef {
    let (depth, rgb) = match kind {
        DatasetKind::Cornell => (format!("{id}d.tiff"), format!("{id}r.png")),
        DatasetKind::Jacquard => (format!("{id}_perfect_depth.tiff"), format!("{id}_RGB.png")),
    };
    SampleRef {
        kind,
        id: id.to_owned(),
        annotations,
        depth: dir.join(depth),
        rgb: dir.join(rgb),
    }
}

fn scan(kind: DatasetKind, dir: &Path, depth: usize, out: &mut Vec<SampleRef>) -> Result<()> {
    let entries = std::fs::read_dir(dir)
        .with_context(|| format!("listing dataset directory {}", dir.display()))?;
    let mut subdirs = Vec::new();
    for entry in entries {
        let entry =
            entry.with_context(|| format!("listing dataset directory {}", dir.display()))?;
        let path = entry.path();
        let file_type = entry
            .file_type()
            .with_context(|| format!("reading {}", path.display()))?;
        if file_type.is_dir() || (file_type.is_symlink() && path.is_dir()) {
            subdirs.push(path);
        } else if let Some(name) = path.file_name().and_then(|n| n.to_str()) {
            if let Some(id) = annotation_id(kind, name) {
                out.push(sample_ref(kind, dir, id, path.clone()));
            }
        }
    }
    if depth < 2 {
        for sub in subdirs {
            scan(kind, &sub, depth + 1, out)?;
        }
    }
    Ok(())
}

/// Every sample of the dataset, ordered by id (then path). An error if the directory
/// cannot be read or holds no annotation file up to two levels down.
pub fn list_samples(spec: &DatasetSpec) -> Result<Vec<SampleRef>> {
    let dir = spec.dir();
    if !dir.is_dir() {
        bail!(
            "dataset directory {} does not exist or is not a directory",
            dir.display()
        );
    }
    let mut out = Vec::new();
    scan(spec.kind(), dir, 0, &mut out)?;
    if out.is_empty() {
        let pattern = match spec.kind() {
            DatasetKind::Cornell => "pcdXXXXcpos.txt",
            DatasetKind::Jacquard => "*_grasps.txt",
        };
        bail!(
            "no {pattern} annotation file in {} or up to two levels below",
            dir.display()
        );
    }
    out.sort_by(|a, b| {
        a.id.cmp(&b.id)
            .then_with(|| a.annotations.cmp(&b.annotations))
    });
    Ok(out)
}

/// Loads a sample for a model with `in_chans` inputs: 1 (depth), 3 (RGB) or 4 (RGB-D,
/// channels depth, r, g, b), its depth normalised by `norm`. The images the channels
/// need must exist; a missing one is an error naming it.
pub fn load_sample(sample: &SampleRef, in_chans: usize, norm: DepthNorm) -> Result<Sample> {
    match sample.kind {
        DatasetKind::Cornell => cornell::load(sample, in_chans, norm),
        DatasetKind::Jacquard => jacquard::load(sample, in_chans, norm),
    }
    .with_context(|| format!("loading sample {}", sample.id))
}

/// Only the ground truth of a sample (no image is read): the rectangles in the 224x224
/// frame and, for Cornell, the crop `(top, left)` they were shifted by.
pub fn load_ground_truth(sample: &SampleRef) -> Result<GroundTruth> {
    match sample.kind {
        DatasetKind::Cornell => cornell::ground_truth(sample),
        DatasetKind::Jacquard => jacquard::ground_truth(sample).map(|gt| (gt, None)),
    }
    .with_context(|| format!("loading the ground truth of sample {}", sample.id))
}

/// Reads a single-channel 32-bit float TIFF (any compression the `tiff` crate decodes,
/// LZW included): `(pixels row-major, width, height)`.
pub fn read_depth_tiff(path: &Path) -> Result<(Vec<f32>, usize, usize)> {
    let file = std::fs::File::open(path)
        .with_context(|| format!("depth image {} is missing or unreadable", path.display()))?;
    let mut dec = tiff::decoder::Decoder::new(std::io::BufReader::new(file))
        .with_context(|| format!("{}: not a TIFF file", path.display()))?;
    let (w, h) = dec
        .dimensions()
        .with_context(|| format!("{}: no image size", path.display()))?;
    let colour = dec
        .colortype()
        .with_context(|| format!("{}: no colour type", path.display()))?;
    if colour != tiff::ColorType::Gray(32) {
        bail!(
            "{}: depth TIFF is {colour:?}, expected single-channel 32-bit float",
            path.display()
        );
    }
    let data = match dec
        .read_image()
        .with_context(|| format!("{}: cannot decode the TIFF image", path.display()))?
    {
        tiff::decoder::DecodingResult::F32(v) => v,
        _ => bail!(
            "{}: depth TIFF samples are not 32-bit floats",
            path.display()
        ),
    };
    let (w, h) = (w as usize, h as usize);
    if data.len() != w * h {
        bail!(
            "{}: decoded {} pixels for a {w}x{h} image",
            path.display(),
            data.len()
        );
    }
    Ok((data, w, h))
}

/// Reads a colour PNG as interleaved RGB8: `(pixels, width, height)`.
pub fn read_rgb_png(path: &Path) -> Result<(Vec<u8>, usize, usize)> {
    if !path.is_file() {
        bail!("RGB image {} is missing", path.display());
    }
    let img = image::open(path)
        .with_context(|| format!("{}: cannot decode the RGB image", path.display()))?
        .to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    Ok((img.into_raw(), w, h))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spec_parses() {
        assert_eq!(
            "cornell:/a/b".parse::<DatasetSpec>().unwrap(),
            DatasetSpec::Cornell("/a/b".into())
        );
        assert_eq!(
            "jacquard:rel".parse::<DatasetSpec>().unwrap(),
            DatasetSpec::Jacquard("rel".into())
        );
        assert!("graspnet:/x".parse::<DatasetSpec>().is_err());
        assert!("/x".parse::<DatasetSpec>().is_err());
        assert!("cornell:".parse::<DatasetSpec>().is_err());
    }

    #[test]
    fn ids_from_names() {
        assert_eq!(
            annotation_id(DatasetKind::Cornell, "pcd0100cpos.txt"),
            Some("pcd0100")
        );
        assert_eq!(annotation_id(DatasetKind::Cornell, "pcd0100cneg.txt"), None);
        assert_eq!(annotation_id(DatasetKind::Cornell, "pcdxcpos.txt"), None);
        assert_eq!(
            annotation_id(DatasetKind::Jacquard, "0_abc_grasps.txt"),
            Some("0_abc")
        );
    }
}
