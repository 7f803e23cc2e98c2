//! The public entry points: [`Model`] (a checked blob) and [`Engine`] (one
//! frame at a time in a caller-provided arena).

#[cfg(feature = "float")]
use half::f16;

use crate::blob::{Blob, BlobError, Header, Precision};
use crate::config::{ModelConfig, MAP_PIXELS, MAX_INPUT_CHANNELS};
use crate::forward::{self, carve, typed, Ctx, Scales};
use crate::grasp::Grasp;
use crate::kernels::{Kernels, PanelGroup};
use crate::maps::{GraspMaps, MapElem, MapScales};
use crate::network::{BlobSource, Network};
use crate::numerics::{Int8, Numerics};
#[cfg(feature = "float")]
use crate::numerics::{F16, F32};
use crate::plan::{MemoryPlan, REGION_ALIGN};
use crate::points::{Observer, Point};
use crate::postprocess::{self, PostError, PostParams};
use crate::preprocess::{self, Crop, DepthFrame, HoleStats, PreprocessError, RgbFrame};

/// The weights of one precision.
#[derive(Clone, Debug)]
enum Weights<'a> {
    #[cfg(feature = "float")]
    F32(Network<'a, f32>),
    #[cfg(feature = "float")]
    F16(Network<'a, f16>),
    Int8(Network<'a, i8>),
}

/// A loaded, fully checked model whose weights stay in the blob's bytes.
#[derive(Clone, Debug)]
pub struct Model<'a> {
    header: Header,
    weights: Weights<'a>,
}

impl<'a> Model<'a> {
    /// Checks `blob` completely (see [`Blob::parse`] and [`BlobError`]) and builds
    /// the network's views into it. Nothing is copied.
    pub fn from_bytes(blob: &'a [u8]) -> Result<Self, BlobError> {
        let blob = Blob::parse(blob)?;
        let header = blob.header().clone();
        let mut src = BlobSource::new(blob.tensors(), header.precision);
        let cfg = header.config;
        let weights = match header.precision {
            #[cfg(feature = "float")]
            Precision::F32 => Weights::F32(Network::load(&cfg, &mut src)?),
            #[cfg(feature = "float")]
            Precision::F16 => Weights::F16(Network::load(&cfg, &mut src)?),
            #[cfg(not(feature = "float"))]
            p @ (Precision::F32 | Precision::F16) => return Err(BlobError::PrecisionNotBuilt(p)),
            Precision::Int8 => Weights::Int8(Network::load(&cfg, &mut src)?),
        };
        if src.remaining() != 0 {
            return Err(BlobError::TrailingTensors(src.remaining()));
        }
        Ok(Self { header, weights })
    }

    /// The architecture.
    pub fn config(&self) -> &ModelConfig {
        &self.header.config
    }

    /// The precision of weights and arithmetic.
    pub fn precision(&self) -> Precision {
        self.header.precision
    }

    /// The int8 activation scales (empty for float models).
    pub fn activation_scales(&self) -> &[f32] {
        &self.header.activation_scales
    }

    /// The memory plan an engine for this model uses.
    pub fn plan(&self) -> MemoryPlan {
        MemoryPlan::new(&self.header.config, self.header.precision)
    }

    /// [`PanelGroup`]s that [`Model::pack_weights`] needs for `kernels`: 0
    /// unless the model is int8 and `kernels`' int8 product takes packed
    /// panels ([`Kernels::packs_i8`]).
    pub fn packed_groups(&self, kernels: &Kernels) -> usize {
        match self.weights {
            Weights::Int8(net) => net.packed_groups(&self.header.config, kernels),
            #[cfg(feature = "float")]
            Weights::F32(_) | Weights::F16(_) => 0,
        }
    }

    /// Packs the int8 weights once, into `store`, in the panels `kernels`'
    /// int8 product takes, so that no product packs them again. Every kernel
    /// set still computes the same bits; the products that take panels
    /// (x86 AVX2 and AVX-512 VNNI: one layout) read them, others read the
    /// blob's rows. Does nothing where
    /// [`Model::packed_groups`] is 0.
    pub fn pack_weights(
        &mut self,
        kernels: &Kernels,
        store: &'a mut [PanelGroup],
    ) -> Result<(), EngineError> {
        let needed = self.packed_groups(kernels);
        if needed == 0 {
            return Ok(());
        }
        if store.len() < needed {
            return Err(EngineError::PanelStoreTooSmall {
                needed,
                found: store.len(),
            });
        }
        let cfg = self.header.config;
        #[allow(irrefutable_let_patterns)] // without the `float` feature int8 is the only precision
        if let Weights::Int8(net) = &mut self.weights {
            net.pack(&cfg, kernels, store);
        }
        Ok(())
    }
}

/// Why the engine could not process a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum EngineError {
    /// The arena is smaller than the plan's [`MemoryPlan::arena_bytes`].
    ArenaTooSmall {
        /// Bytes the plan needs.
        needed: usize,
        /// Bytes given.
        found: usize,
    },
    /// The store given to [`Model::pack_weights`] is shorter than [`Model::packed_groups`].
    PanelStoreTooSmall {
        /// Groups the model's panels need.
        needed: usize,
        /// Groups given.
        found: usize,
    },
    /// A prepared input has the wrong number of values.
    InputLength {
        /// `C_in * 224 * 224`.
        expected: usize,
        /// Values given.
        found: usize,
    },
    /// A prepared input holds NaN or infinite values.
    NonFiniteInput,
    /// RGB was given to a depth-only model, or the other way round.
    WrongChannels {
        /// Input channels of the model.
        model: u8,
    },
    /// [`Engine::infer`] was called before every input channel was prepared.
    InputIncomplete,
    /// Grasps or maps were asked for before [`Engine::infer`].
    NoOutput,
    /// Preprocessing rejected the frame.
    Preprocess(PreprocessError),
    /// Post-processing rejected its parameters.
    Postprocess(PostError),
}

impl core::fmt::Display for EngineError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::ArenaTooSmall { needed, found } => {
                write!(
                    f,
                    "working memory of {found} bytes is too small: the model needs {needed}"
                )
            }
            Self::PanelStoreTooSmall { needed, found } => write!(
                f,
                "a store of {found} panel groups is too small for the packed weights: they need {needed}"
            ),
            Self::InputLength { expected, found } => {
                write!(f, "input has {found} values, the model needs {expected}")
            }
            Self::NonFiniteInput => f.write_str("input holds NaN or infinite values"),
            Self::WrongChannels { model } => write!(
                f,
                "the model takes {model} input channel(s): {}",
                match model {
                    1 => "depth only",
                    3 => "RGB only",
                    _ => "depth and RGB",
                }
            ),
            Self::InputIncomplete => {
                f.write_str("not every input channel of the model was prepared")
            }
            Self::NoOutput => f.write_str("no inference has run on the current input"),
            Self::Preprocess(e) => write!(f, "preprocessing: {e}"),
            Self::Postprocess(e) => write!(f, "post-processing: {e}"),
        }
    }
}

impl From<PreprocessError> for EngineError {
    fn from(e: PreprocessError) -> Self {
        Self::Preprocess(e)
    }
}

impl From<PostError> for EngineError {
    fn from(e: PostError) -> Self {
        Self::Postprocess(e)
    }
}

/// Which output plane.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Plane {
    /// Grasp quality (blurred after [`Engine::detect`]).
    Quality,
    /// Grasp angle in radians.
    Angle,
    /// Gripper opening in pixels (width head x 150).
    Width,
}

/// Runs a [`Model`] on one frame at a time, in a caller-provided arena.
///
/// Nothing allocates: every buffer of a frame lives in the arena at the
/// offsets of the model's [`MemoryPlan`].
pub struct Engine<'m, 'a> {
    model: &'m Model<'m>,
    arena: &'a mut [u8],
    plan: MemoryPlan,
    kernels: Kernels,
    /// Scale of each stored input channel: its own largest magnitude over 127
    /// in int8 (1 for the float precisions), so no frame clips and a shallow
    /// scene keeps its relief.
    input_scales: [f32; MAX_INPUT_CHANNELS],
    channels_ready: u8,
    output_ready: bool,
}

impl<'m, 'a> Engine<'m, 'a> {
    /// An engine for `model` working in `arena`, which must hold at least
    /// `model.plan().arena_bytes()` bytes (any alignment). It uses the fastest
    /// matrix kernels the CPU runs ([`Kernels::detect`]).
    pub fn new(model: &'m Model<'m>, arena: &'a mut [u8]) -> Result<Self, EngineError> {
        let plan = model.plan();
        let found = arena.len();
        let skip = arena.as_ptr().align_offset(REGION_ALIGN);
        let arena = arena
            .get_mut(skip..)
            .and_then(|a| a.get_mut(..plan.working_bytes()))
            .ok_or(EngineError::ArenaTooSmall {
                needed: plan.arena_bytes(),
                found,
            })?;
        Ok(Self {
            model,
            arena,
            plan,
            kernels: Kernels::detect(),
            input_scales: [1.0; MAX_INPUT_CHANNELS],
            channels_ready: 0,
            output_ready: false,
        })
    }

    /// Uses `kernels` for the matrix products (see [`Kernels`]).
    pub fn set_kernels(&mut self, kernels: Kernels) {
        self.kernels = kernels;
    }

    /// The matrix kernels in use.
    pub fn kernels(&self) -> Kernels {
        self.kernels
    }

    /// The model.
    pub fn model(&self) -> &Model<'m> {
        self.model
    }

    /// The memory plan in use.
    pub fn plan(&self) -> &MemoryPlan {
        &self.plan
    }

    fn scales(&self) -> Scales<'m> {
        Scales(self.model.activation_scales())
    }

    fn all_channels(&self) -> u8 {
        (1u8 << self.model.config().in_chans) - 1
    }

    /// Stores an already normalised input (`C_in x 224 x 224`, channel-first,
    /// channels `[depth, r, g, b]` as the reference).
    pub fn set_input(&mut self, input: &[f32]) -> Result<(), EngineError> {
        self.set_input_observed(input, &mut ())
    }

    /// As [`Engine::set_input`], reporting the input to `obs`.
    pub fn set_input_observed(
        &mut self,
        input: &[f32],
        obs: &mut dyn Observer,
    ) -> Result<(), EngineError> {
        let expected = self.model.config().input_channels() * MAP_PIXELS;
        if input.len() != expected {
            return Err(EngineError::InputLength {
                expected,
                found: input.len(),
            });
        }
        if !input.iter().all(|v| v.is_finite()) {
            return Err(EngineError::NonFiniteInput);
        }
        for (ch, plane) in input.chunks_exact(MAP_PIXELS).enumerate() {
            self.store_channel(ch, plane, obs);
        }
        self.channels_ready = self.all_channels();
        self.output_ready = false;
        Ok(())
    }

    /// Crops, fills holes in and normalises a depth frame (as the model's
    /// [`crate::config::DepthNorm`] says) into input channel 0.
    pub fn prepare_depth(
        &mut self,
        frame: &DepthFrame<'_>,
        crop: Crop,
    ) -> Result<HoleStats, EngineError> {
        if self.model.config().in_chans == 3 {
            return Err(EngineError::WrongChannels { model: 3 });
        }
        let [plane] = carve(self.arena, [self.plan.prepare]);
        let plane: &mut [f32] = &mut typed(plane)[..MAP_PIXELS];
        let norm = self.model.config().depth_norm;
        let stats = preprocess::prepare_depth(frame, crop, norm, plane)?;
        self.with_prepared(0, 1)?;
        self.channels_ready |= 1;
        Ok(stats)
    }

    /// Crops and normalises an RGB frame into the RGB input channels.
    pub fn prepare_rgb(&mut self, frame: &RgbFrame<'_>, crop: Crop) -> Result<(), EngineError> {
        let chans = self.model.config().in_chans;
        if chans == 1 {
            return Err(EngineError::WrongChannels { model: 1 });
        }
        let [planes] = carve(self.arena, [self.plan.prepare]);
        let planes: &mut [f32] = &mut typed(planes)[..3 * MAP_PIXELS];
        preprocess::prepare_rgb(frame, crop, planes)?;
        let first = chans as usize - 3;
        self.with_prepared(first, 3)?;
        self.channels_ready |= 0b111 << first;
        Ok(())
    }

    /// Moves `count` prepared planes into input channels `first..`.
    fn with_prepared(&mut self, first: usize, count: usize) -> Result<(), EngineError> {
        let [input, prepare] = carve(self.arena, [self.plan.input, self.plan.prepare]);
        let prepared: &[f32] = &typed(prepare)[..count * MAP_PIXELS];
        let scales = &mut self.input_scales[first..first + count];
        match self.model.weights {
            #[cfg(feature = "float")]
            Weights::F32(_) | Weights::F16(_) => {
                store_planes::<F32>(typed(input), first, prepared, scales, &mut ())
            }
            Weights::Int8(_) => {
                store_planes::<Int8>(typed(input), first, prepared, scales, &mut ())
            }
        }
        self.output_ready = false;
        Ok(())
    }

    fn store_channel(&mut self, ch: usize, plane: &[f32], obs: &mut dyn Observer) {
        let [input] = carve(self.arena, [self.plan.input]);
        let scales = &mut self.input_scales[ch..ch + 1];
        match self.model.weights {
            #[cfg(feature = "float")]
            Weights::F32(_) | Weights::F16(_) => {
                store_planes::<F32>(typed(input), ch, plane, scales, obs)
            }
            Weights::Int8(_) => store_planes::<Int8>(typed(input), ch, plane, scales, obs),
        }
    }

    /// Runs the network on the stored input, writing the output planes.
    pub fn infer(&mut self) -> Result<(), EngineError> {
        self.infer_observed(&mut ())
    }

    /// As [`Engine::infer`], reporting every activation point to `obs`.
    pub fn infer_observed(&mut self, obs: &mut dyn Observer) -> Result<(), EngineError> {
        if self.channels_ready != self.all_channels() {
            return Err(EngineError::InputIncomplete);
        }
        let cfg = *self.model.config();
        let scales = Scales(self.model.activation_scales());
        let mut ctx = Ctx::new(
            &self.kernels,
            scales,
            &self.input_scales,
            cfg.layernorm_eps,
            obs,
        );
        match &self.model.weights {
            #[cfg(feature = "float")]
            Weights::F32(net) => forward::run::<F32>(net, &cfg, &self.plan, self.arena, &mut ctx),
            #[cfg(feature = "float")]
            Weights::F16(net) => forward::run::<F16>(net, &cfg, &self.plan, self.arena, &mut ctx),
            Weights::Int8(net) => forward::run::<Int8>(net, &cfg, &self.plan, self.arena, &mut ctx),
        }
        self.output_ready = true;
        Ok(())
    }

    /// Post-processes the output planes into at most `N` grasps, strongest
    /// first (the reference's blur and peak search; the quality plane is
    /// blurred in place, so [`Plane::Quality`] reads blurred values afterwards).
    pub fn detect<const N: usize>(
        &mut self,
        params: &PostParams,
    ) -> Result<heapless::Vec<Grasp, N>, EngineError> {
        if !self.output_ready {
            return Err(EngineError::NoOutput);
        }
        let maps = self.scales().maps();
        let mut out = heapless::Vec::new();
        match self.model.weights {
            #[cfg(feature = "float")]
            Weights::F32(_) | Weights::F16(_) => detect_in::<F32, N>(
                &self.kernels,
                self.arena,
                &self.plan,
                maps,
                params,
                &mut out,
            )?,
            Weights::Int8(_) => detect_in::<Int8, N>(
                &self.kernels,
                self.arena,
                &self.plan,
                maps,
                params,
                &mut out,
            )?,
        }
        Ok(out)
    }

    /// Decoded value of an output plane at `pixel` (row-major, 224x224):
    /// quality, angle in radians, or opening in pixels.
    pub fn map_value(&self, plane: Plane, pixel: usize) -> Result<f32, EngineError> {
        if !self.output_ready {
            return Err(EngineError::NoOutput);
        }
        let pixel = pixel.min(MAP_PIXELS - 1);
        let maps = self.scales().maps();
        Ok(match self.model.weights {
            #[cfg(feature = "float")]
            Weights::F32(_) | Weights::F16(_) => {
                read_plane::<F32>(self.arena, &self.plan, maps, plane, pixel)
            }
            Weights::Int8(_) => read_plane::<Int8>(self.arena, &self.plan, maps, plane, pixel),
        })
    }
}

/// Stores `planes` (whole channels) as input channels `first..`, each at the
/// scale of its own range, which it records in `scales` (one per plane).
fn store_planes<N: Numerics>(
    input: &mut [N::Act],
    first: usize,
    planes: &[f32],
    scales: &mut [f32],
    obs: &mut dyn Observer,
) {
    let start = first * MAP_PIXELS;
    obs.observe(Point::Input, start, planes);
    let stored = input[start..start + planes.len()].chunks_exact_mut(MAP_PIXELS);
    for ((dst, plane), scale) in stored.zip(planes.chunks_exact(MAP_PIXELS)).zip(scales) {
        // An all-zero plane stores zeros whatever the scale.
        *scale = match N::row_scale(plane) {
            s if s > 0.0 => s,
            _ => 1.0,
        };
        N::store_row(plane, 1.0 / *scale, dst);
    }
}

fn detect_in<N: Numerics, const K: usize>(
    kernels: &Kernels,
    arena: &mut [u8],
    plan: &MemoryPlan,
    scales: MapScales,
    params: &PostParams,
    out: &mut heapless::Vec<Grasp, K>,
) -> Result<(), PostError> {
    let [q, a, w] = carve(arena, [plan.quality, plan.angle, plan.width]);
    let mut maps = GraspMaps::<N::Quality, N::Angle, N::Width> {
        quality: typed(q),
        angle: typed(a),
        width: typed(w),
        scales,
    };
    postprocess::detect_grasps_with(kernels, &mut maps, params, out)
}

fn read_plane<N: Numerics>(
    arena: &[u8],
    plan: &MemoryPlan,
    scales: MapScales,
    plane: Plane,
    pixel: usize,
) -> f32 {
    fn at<T: MapElem>(arena: &[u8], offset: usize, pixel: usize, scale: f32) -> f32 {
        let size = core::mem::size_of::<T>();
        let bytes = &arena[offset + pixel * size..][..size];
        bytemuck::pod_read_unaligned::<T>(bytes).decode(scale)
    }
    match plane {
        Plane::Quality => at::<N::Quality>(arena, plan.quality.offset, pixel, scales.quality),
        Plane::Angle => at::<N::Angle>(arena, plan.angle.offset, pixel, scales.angle),
        Plane::Width => {
            at::<N::Width>(arena, plan.width.offset, pixel, scales.width)
                * PostParams::default().width_scale
        }
    }
}
