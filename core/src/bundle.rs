//! The model format: a [`PolicyBundle`] (the flow network, the retrieval network if the form
//! needs one, the sampler's hyperparameters and the observation normalisation) as a
//! self-checking byte blob.
//!
//! # Layout
//!
//! ```text
//! postcard(BundleHeader) | body: flow, retrieval, obs_norm as f32 LE | CRC-32/ISCSI, 4 bytes LE
//! ```
//!
//! The header starts with the 4 raw magic bytes and records the format version, the network
//! dimensions, the body length, the sampler's hyperparameters, (from version 2) the
//! [`FlowForm`] the networks were trained in and (from version 4) the fault context the flow
//! network is conditioned on, so a loader can reject a blob for the wrong firmware *before*
//! decoding any weights. The CRC covers header and body. The body is every
//! weight as 4 little-endian bytes, each network's parameter blocks in order, then the
//! normalisation's mean and scale (the layout postcard gives these structs, which wrote it
//! before), so it is exactly `4 × (flow params + retrieval params + 2·S)` bytes.
//!
//! | version | what changed | read by this build as |
//! |---|---|---|
//! | 1 | first | the reference form, both networks `H` wide |
//! | 2 | the flow form in the header | both networks `H` wide |
//! | 3 | the retrieval network's own width `HR` in [`Dims`] | written now for a bundle without a context |
//! | 4 | the context ([`ContextInfo`]: its layout and the range trained on), `None` for none | written now for a conditioned bundle |
//!
//! A version is written only when the bundle needs it: an unconditioned bundle is still
//! written as version 3, byte for byte as before version 4 existed, so firmware built before
//! it loads every unconditioned blob this build writes.
//!
//! # Conditioned bundles
//!
//! A bundle type whose state is [`CONDITIONED_STATE`] wide is conditioned: the flow network's
//! state input is the observation followed by the fault context `c` ([`crate::context`]), and
//! its blob must carry a [`ContextInfo`] of this build's [`LAYOUT`]. A bundle type of any
//! other state width carries none. A blob that differs — another layout, a context where the
//! loader feeds none, or none where it feeds one — is refused with
//! [`BundleError::ContextMismatch`] before its dimensions are compared, so the message names
//! the context, not the state width. Loading a conditioned blob on a device:
//!
//! ```
//! use faultflow_core::bundle::{ContextInfo, ObsNorm, PolicyBundle, SamplerParams};
//! use faultflow_core::context::{BOUNDS, CONDITIONED_STATE, Context, LAYOUT};
//! use faultflow_core::nn::{FlowNet, RetrievalNet};
//! use faultflow_core::{ACT, FlowForm, ReacherParams};
//!
//! type Conditioned = PolicyBundle<CONDITIONED_STATE, ACT, 56, 0>;
//! let b = Conditioned {
//!     sampler: SamplerParams::DEFAULT,
//!     form: FlowForm::LOG_RESIDUAL,
//!     flow: FlowNet::zeroed(),
//!     retrieval: RetrievalNet::zeroed(),
//!     obs_norm: ObsNorm::IDENTITY,
//!     context: Some(ContextInfo { layout: LAYOUT, bounds: BOUNDS }),
//! };
//! let mut blob = vec![0u8; Conditioned::MAX_ENCODED_LEN];
//! let n = b.encode(&mut blob)?;
//! let back = Conditioned::decode(&blob[..n])?;
//! // The identifier's estimate, clamped into the range the network was trained on.
//! let mut c = Context::of(&ReacherParams::HEALTHY);
//! c.clamp_to(&back.context.map_or(BOUNDS, |x| x.bounds));
//! # Ok::<(), faultflow_core::BundleError>(())
//! ```
//!
//! `HR = 0` is a bundle without a retrieval network (its type keeps only a constant output
//! bias, 4·S bytes): the observed-parent form never reads one, and on the device its
//! weights, gradient and moments are better spent on a wider flow network. Such a bundle must
//! carry an observed-parent form ([`BundleError::NeedsRetrieval`] otherwise).
//!
//! One decoder: [`PolicyBundle::decode_into`] checks a blob and reads its weights into the
//! caller's networks in place (a device's static ones); [`PolicyBundle::decode`] is it into
//! a new bundle. Neither panics: every byte string yields a bundle or a [`BundleError`],
//! checked in this order: truncated/bad magic, header decoding, version, length
//! (truncated/trailing bytes), CRC, context layout, dimensions, hyperparameters, form and
//! context range, finiteness of every weight. The body's layout is defined once, for the encoder and the decoder.

use crate::context::{BOUNDS, CONDITIONED_STATE, CTX, LAYOUT};
use crate::form::FlowForm;
use crate::nn::{FlowNet, Params, RetrievalNet};
use crate::sampler::{ActionBox, SampleMode};
use core::fmt;
use serde::{Deserialize, Serialize};
use serde_with::serde_as;

/// First four bytes of every bundle.
pub const MAGIC: [u8; 4] = *b"FFPB";
/// The newest format version this build writes (it reads it and every version down to
/// [`FORMAT_VERSION_MIN`]); only conditioned bundles need it ([`PolicyBundle::VERSION`]).
pub const FORMAT_VERSION: u16 = 4;
/// The version this build writes for a bundle without a context: the newest before the
/// context existed, so older firmware keeps loading unconditioned blobs.
pub const FORMAT_VERSION_UNCONDITIONED: u16 = 3;
/// The oldest version this build reads (no flow form: the reference form).
pub const FORMAT_VERSION_MIN: u16 = 1;
/// Upper bound of an encoded header without a context (postcard varints of its fields).
pub const HEADER_MAX: usize = 96;
/// What a context adds to a header at most: the `Some` tag, the layout's varint and the
/// `2·CTX` bounds.
pub const CONTEXT_HEADER_MAX: usize = 1 + 3 + 4 * 2 * CTX;

const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);

/// What the sampler and the fine-tuner need to run the networks as they were trained.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SamplerParams {
    /// Lower bound of every action component.
    pub action_low: f32,
    /// Upper bound of every action component.
    pub action_high: f32,
    /// Candidates `M` per action selection when exploring.
    pub explore_candidates: u32,
    /// Candidates `M` per action selection when evaluating.
    pub eval_candidates: u32,
    /// Default mode of the deployed policy.
    pub mode: SampleMode,
    /// `K`, uniform actions per state in the flow-matching loss during training.
    pub flow_actions: u32,
    /// `R = reward_shift + r_last` in the terminal target.
    pub reward_shift: f32,
}

impl SamplerParams {
    /// Reacher defaults: actions in `[−1, 1]`, `M = 256` for both modes, argmax, `K = 15`.
    pub const DEFAULT: Self = Self {
        action_low: -1.0,
        action_high: 1.0,
        explore_candidates: 256,
        eval_candidates: 256,
        mode: SampleMode::Argmax,
        flow_actions: 15,
        reward_shift: 1.0,
    };

    /// The action box these parameters describe.
    pub fn action_box<const A: usize>(&self) -> ActionBox<f32, A> {
        ActionBox::uniform(self.action_low, self.action_high)
    }

    fn is_valid(&self) -> bool {
        self.action_box::<1>().is_valid()
            && self.explore_candidates > 0
            && self.eval_candidates > 0
            && self.reward_shift.is_finite()
    }
}

impl Default for SamplerParams {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// The fixed-layout front of a blob.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct BundleHeader {
    /// [`MAGIC`].
    pub magic: [u8; 4],
    /// [`FORMAT_VERSION`].
    pub version: u16,
    /// Network dimensions.
    pub dims: Dims,
    /// Bytes of the body that follows the header.
    pub body_len: u32,
    /// Sampler hyperparameters.
    pub sampler: SamplerParams,
    /// How the networks are read and were trained (version 1: the reference).
    pub form: FlowForm,
    /// The context the flow network is conditioned on (`None` before version 4, and for an
    /// unconditioned bundle). Skipped by this struct's own serde form, which is version 3's
    /// layout: version 4 writes it after that layout.
    #[serde(skip)]
    pub context: Option<ContextInfo>,
}

/// What a conditioned flow network's context input was trained on (version 4).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ContextInfo {
    /// The layout of `c` ([`LAYOUT`] in this build): which arm parameter each input is.
    pub layout: u16,
    /// Per component `[lo, hi]`, inside [`BOUNDS`]: the range of `c` the network was trained
    /// on. A loader clamps the `c` it feeds into it ([`crate::Context::clamp_to`]), so an
    /// estimate never leaves what the network has seen.
    pub bounds: [[f32; 2]; CTX],
}

impl ContextInfo {
    /// This build's layout with the widest range, [`BOUNDS`].
    pub const WIDEST: Self = Self {
        layout: LAYOUT,
        bounds: BOUNDS,
    };

    /// True when every range is finite, ordered and inside [`BOUNDS`].
    pub fn is_valid(&self) -> bool {
        self.bounds
            .iter()
            .zip(&BOUNDS)
            .all(|(&[lo, hi], &[blo, bhi])| {
                lo.is_finite() && hi.is_finite() && blo <= lo && lo <= hi && hi <= bhi
            })
    }
}

/// The header of version 4: version 3's layout ([`BundleHeader`]'s serde form), then the
/// context.
#[derive(Serialize, Deserialize)]
struct HeaderV4 {
    head: BundleHeader,
    context: Option<ContextInfo>,
}

/// The header of version 2: version 1's, then the form (postcard lays a nested struct out as
/// its fields in order, so this is the flat version-2 layout).
#[derive(Deserialize)]
struct HeaderV2 {
    v1: HeaderV1,
    form: FlowForm,
}

/// The header of version 1 (one hidden width for both networks, no form).
#[derive(Deserialize)]
struct HeaderV1 {
    magic: [u8; 4],
    version: u16,
    dims: DimsV2,
    body_len: u32,
    sampler: SamplerParams,
}

impl HeaderV1 {
    fn with_form(self, form: FlowForm) -> BundleHeader {
        BundleHeader {
            magic: self.magic,
            version: self.version,
            dims: self.dims.into(),
            body_len: self.body_len,
            sampler: self.sampler,
            form,
            context: None,
        }
    }
}

/// Dimensions in versions 1 and 2: both networks `hidden` wide.
#[derive(Deserialize)]
struct DimsV2 {
    state: u32,
    action: u32,
    hidden: u32,
}

impl From<DimsV2> for Dims {
    fn from(d: DimsV2) -> Self {
        Self {
            state: d.state,
            action: d.action,
            hidden: d.hidden,
            retrieval_hidden: d.hidden,
        }
    }
}

/// Network dimensions recorded in a blob.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Dims {
    /// State size `S`.
    pub state: u32,
    /// Action size `A`.
    pub action: u32,
    /// Hidden width `H` of the flow network.
    pub hidden: u32,
    /// Hidden width `HR` of the retrieval network (0: none; before version 3: `H`).
    pub retrieval_hidden: u32,
}

/// Observation normalisation `x ↦ (x − mean) · scale`, applied before the networks (and to
/// observations stored for fine-tuning). The identity when unused.
#[serde_as]
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsNorm<const S: usize> {
    /// Subtracted first.
    #[serde_as(as = "[_; S]")]
    pub mean: [f32; S],
    /// Multiplied after (1 / standard deviation).
    #[serde_as(as = "[_; S]")]
    pub scale: [f32; S],
}

impl<const S: usize> ObsNorm<S> {
    /// No normalisation.
    pub const IDENTITY: Self = Self {
        mean: [0.0; S],
        scale: [1.0; S],
    };

    /// Normalises `obs` into `out`.
    pub fn apply(&self, obs: &[f32; S], out: &mut [f32; S]) {
        for (((o, x), m), s) in out.iter_mut().zip(obs).zip(&self.mean).zip(&self.scale) {
            *o = (*x - *m) * *s;
        }
    }
}

impl<const S: usize> Default for ObsNorm<S> {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// Why a blob was rejected (decoding) or could not be written (encoding).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum BundleError {
    /// The blob does not start with [`MAGIC`].
    BadMagic,
    /// A version this build cannot read.
    UnsupportedVersion {
        /// Version in the blob.
        found: u16,
    },
    /// The blob's networks have other dimensions than the type it is loaded into.
    DimensionMismatch {
        /// Dimensions of the type.
        expected: Dims,
        /// Dimensions in the blob.
        found: Dims,
    },
    /// The checksum does not match (the blob is corrupt).
    CrcMismatch {
        /// CRC stored in the blob.
        stored: u32,
        /// CRC computed over its contents.
        computed: u32,
    },
    /// The blob ends before its header or body does.
    Truncated,
    /// Bytes follow the checksum.
    TrailingBytes {
        /// How many.
        extra: u32,
    },
    /// The header or body does not decode, or a hyperparameter is invalid.
    Malformed,
    /// A weight is NaN or infinite.
    NonFinite,
    /// The form takes parents from a retrieval network, and the bundle has none (`HR = 0`).
    NeedsRetrieval,
    /// The blob's context is not the one the loader feeds: another layout, a context where
    /// the loader is unconditioned, or none where it is conditioned (`None`: no context).
    ContextMismatch {
        /// The layout the loader computes (`None`: an unconditioned loader).
        expected: Option<u16>,
        /// The layout in the blob (`None`: an unconditioned blob).
        found: Option<u16>,
    },
    /// The output buffer is too small to encode into.
    BufferTooSmall,
}

impl fmt::Display for BundleError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadMagic => f.write_str("not a faultflow policy bundle (bad magic)"),
            Self::UnsupportedVersion { found } => {
                write!(
                    f,
                    "bundle format version {found} is not supported (this build reads {FORMAT_VERSION_MIN} to {FORMAT_VERSION})"
                )
            }
            Self::DimensionMismatch { expected, found } => write!(
                f,
                "bundle is for S={} A={} H={} HR={}, expected S={} A={} H={} HR={} \
                 (HR: the retrieval network's width, 0 for none)",
                found.state,
                found.action,
                found.hidden,
                found.retrieval_hidden,
                expected.state,
                expected.action,
                expected.hidden,
                expected.retrieval_hidden
            ),
            Self::CrcMismatch { stored, computed } => {
                write!(
                    f,
                    "bundle CRC mismatch (stored {stored:#010x}, computed {computed:#010x})"
                )
            }
            Self::Truncated => f.write_str("bundle is truncated"),
            Self::TrailingBytes { extra } => write!(f, "{extra} trailing bytes after the bundle"),
            Self::Malformed => f.write_str("bundle contents do not decode"),
            Self::NonFinite => f.write_str("bundle holds non-finite weights"),
            Self::NeedsRetrieval => f.write_str(
                "bundle's flow form reads retrieved parents but it has no retrieval network",
            ),
            Self::ContextMismatch { expected, found } => match (expected, found) {
                (Some(e), Some(x)) => write!(
                    f,
                    "bundle is conditioned on context layout {x}, this loader computes layout {e}"
                ),
                (None, Some(x)) => write!(
                    f,
                    "bundle is conditioned on a fault context (layout {x}) and this loader feeds \
                     none: load it as a conditioned network (state {CONDITIONED_STATE})"
                ),
                (Some(e), None) => write!(
                    f,
                    "bundle has no fault context and this loader feeds one (layout {e}): load it \
                     as an unconditioned network"
                ),
                (None, None) => f.write_str("bundle context mismatch"),
            },
            Self::BufferTooSmall => f.write_str("output buffer too small for the bundle"),
        }
    }
}

impl core::error::Error for BundleError {}

/// Everything a device needs to act and to keep learning: a flow network `H` wide and a
/// retrieval network `HR` wide (`HR = 0`: none, for observed-parent forms).
///
/// # Example
///
/// ```
/// use faultflow_core::bundle::{BundleError, ObsNorm, PolicyBundle, SamplerParams, Target};
/// use faultflow_core::nn::{FlowNet, RetrievalNet};
/// use faultflow_core::{FlowForm, SplitMix64};
///
/// // No retrieval network (HR = 0), so an observed-parent form.
/// type Bundle = PolicyBundle<10, 2, 16, 0>;
/// let mut b = Bundle {
///     sampler: SamplerParams::DEFAULT,
///     form: FlowForm::LOG_RESIDUAL,
///     flow: FlowNet::zeroed(),
///     retrieval: RetrievalNet::zeroed(),
///     obs_norm: ObsNorm::IDENTITY,
///     context: None,
/// };
/// b.flow.init(&mut SplitMix64::new(7));
/// let mut blob = [0u8; Bundle::MAX_ENCODED_LEN];
/// let n = b.encode(&mut blob)?;
/// assert_eq!(Bundle::decode(&blob[..n])?, b);
///
/// // In place, into networks the caller owns (a device's statics): no bundle on the stack.
/// let (mut flow, mut retrieval) = (FlowNet::zeroed(), RetrievalNet::zeroed());
/// let meta = Bundle::decode_into(&blob[..n], &mut flow, &mut retrieval, Target::Both)?;
/// assert_eq!((&flow, meta.form, meta.sampler), (&b.flow, b.form, b.sampler));
///
/// // A corrupt blob is a typed error, never a panic.
/// blob[n / 2] ^= 1;
/// let err = Bundle::decode_into(&blob[..n], &mut flow, &mut retrieval, Target::Both);
/// assert!(matches!(err, Err(BundleError::CrcMismatch { .. })));
/// # Ok::<(), BundleError>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyBundle<const S: usize, const A: usize, const H: usize, const HR: usize> {
    /// Sampler hyperparameters.
    pub sampler: SamplerParams,
    /// The flow form of the networks.
    pub form: FlowForm,
    /// Edge-flow network.
    pub flow: FlowNet<f32, S, A, H>,
    /// Retrieval network.
    pub retrieval: RetrievalNet<f32, S, A, HR>,
    /// Observation normalisation.
    pub obs_norm: ObsNorm<S>,
    /// The context the flow network is conditioned on: `Some` exactly when `S` is
    /// [`CONDITIONED_STATE`] (see the module docs).
    pub context: Option<ContextInfo>,
}

/// What a bundle carries besides the weights: what [`PolicyBundle::decode_into`] returns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BundleMeta<const S: usize> {
    /// Sampler hyperparameters.
    pub sampler: SamplerParams,
    /// The flow form the networks are read and fine-tuned in.
    pub form: FlowForm,
    /// Observation normalisation.
    pub obs_norm: ObsNorm<S>,
    /// The context the flow network is conditioned on (`None`: unconditioned).
    pub context: Option<ContextInfo>,
}

/// Which networks [`PolicyBundle::decode_into`] writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    /// Both (a device's boot).
    Both,
    /// Only the retrieval network; the flow network's weights are skipped unread (a device
    /// restoring its factory retrieval network after a divergence, its flow network kept).
    RetrievalOnly,
}

/// One run of `f32`s of the body, in [`body_layout`] order.
#[derive(Clone, Copy)]
enum Part {
    Flow(usize),
    Retrieval(usize),
    Mean,
    Scale,
}

/// The body's layout, the one definition the encoder and the decoder share: the flow
/// network's parameter blocks ([`Params::block`] order), the retrieval network's, then the
/// normalisation's mean and scale, every scalar a little-endian `f32`. It is the layout
/// postcard gave these structs' fields (fixed arrays, no length prefixes), which the blobs
/// written before it pin (`firmware-sim/app/tests/checked_in_blobs.rs`).
fn body_layout<const S: usize, const A: usize, const H: usize, const HR: usize>()
-> impl Iterator<Item = Part> {
    let flow = <FlowNet<f32, S, A, H> as Params<f32>>::BLOCKS;
    let retrieval = <RetrievalNet<f32, S, A, HR> as Params<f32>>::BLOCKS;
    (0..flow)
        .map(Part::Flow)
        .chain((0..retrieval).map(Part::Retrieval))
        .chain([Part::Mean, Part::Scale])
}

/// Reads consecutive little-endian `f32`s, refusing non-finite ones.
struct F32Reader<'a> {
    bytes: &'a [u8],
}

impl F32Reader<'_> {
    fn fill(&mut self, out: &mut [f32]) -> Result<(), BundleError> {
        for x in out.iter_mut() {
            let (head, rest) = self
                .bytes
                .split_first_chunk::<4>()
                .ok_or(BundleError::Truncated)?;
            let v = f32::from_le_bytes(*head);
            if !v.is_finite() {
                return Err(BundleError::NonFinite);
            }
            *x = v;
            self.bytes = rest;
        }
        Ok(())
    }

    fn skip(&mut self, n: usize) -> Result<(), BundleError> {
        let n = n.checked_mul(4).ok_or(BundleError::Truncated)?;
        self.bytes = self.bytes.get(n..).ok_or(BundleError::Truncated)?;
        Ok(())
    }
}

impl<const S: usize, const A: usize, const H: usize, const HR: usize> PolicyBundle<S, A, H, HR> {
    /// The dimensions of this type.
    pub const DIMS: Dims = Dims {
        state: S as u32,
        action: A as u32,
        hidden: H as u32,
        retrieval_hidden: HR as u32,
    };
    /// Exact body size in bytes.
    pub const BODY_LEN: usize =
        4 * (FlowNet::<f32, S, A, H>::PARAMS + RetrievalNet::<f32, S, A, HR>::PARAMS + 2 * S);
    /// The context layout this type's blobs carry (`None`: unconditioned): [`LAYOUT`] when
    /// `S` is [`CONDITIONED_STATE`].
    pub const CONTEXT_LAYOUT: Option<u16> = if S == CONDITIONED_STATE {
        Some(LAYOUT)
    } else {
        None
    };
    /// The format version this type's blobs are written in: [`FORMAT_VERSION`] when
    /// conditioned, else [`FORMAT_VERSION_UNCONDITIONED`].
    pub const VERSION: u16 = if Self::CONTEXT_LAYOUT.is_some() {
        FORMAT_VERSION
    } else {
        FORMAT_VERSION_UNCONDITIONED
    };
    /// An upper bound of the encoded size (a buffer this large always suffices).
    pub const MAX_ENCODED_LEN: usize = HEADER_MAX
        + if Self::CONTEXT_LAYOUT.is_some() {
            CONTEXT_HEADER_MAX
        } else {
            0
        }
        + Self::BODY_LEN
        + 4;

    /// [`BundleError::ContextMismatch`] unless `found` is the layout this type carries.
    fn check_context(found: Option<u16>) -> Result<(), BundleError> {
        if found == Self::CONTEXT_LAYOUT {
            Ok(())
        } else {
            Err(BundleError::ContextMismatch {
                expected: Self::CONTEXT_LAYOUT,
                found,
            })
        }
    }

    /// Writes the blob into `buf`, returning its length. Refuses what the decoder would: a
    /// form that needs the missing retrieval network, a context that does not match `S`
    /// ([`BundleError::ContextMismatch`]) or a context range outside [`BOUNDS`]
    /// ([`BundleError::Malformed`]).
    pub fn encode(&self, buf: &mut [u8]) -> Result<usize, BundleError> {
        if !self.form.runs_with_retrieval_width(HR) {
            return Err(BundleError::NeedsRetrieval);
        }
        Self::check_context(self.context.map(|c| c.layout))?;
        if self.context.is_some_and(|c| !c.is_valid()) {
            return Err(BundleError::Malformed);
        }
        let header = BundleHeader {
            magic: MAGIC,
            version: Self::VERSION,
            dims: Self::DIMS,
            body_len: u32::try_from(Self::BODY_LEN).map_err(|_| BundleError::BufferTooSmall)?,
            sampler: self.sampler,
            form: self.form,
            context: self.context,
        };
        let written = match self.context {
            // Version 3 has no context field at all: the bytes of before version 4.
            None => postcard::to_slice(&header, buf),
            Some(_) => postcard::to_slice(
                &HeaderV4 {
                    head: header,
                    context: header.context,
                },
                buf,
            ),
        };
        let head_len = written.map_err(|_| BundleError::BufferTooSmall)?.len();
        let content = head_len + Self::BODY_LEN;
        let mut body = buf
            .get_mut(head_len..content)
            .ok_or(BundleError::BufferTooSmall)?;
        for part in body_layout::<S, A, H, HR>() {
            let xs: &[f32] = match part {
                Part::Flow(i) => self.flow.block(i),
                Part::Retrieval(i) => self.retrieval.block(i),
                Part::Mean => &self.obs_norm.mean,
                Part::Scale => &self.obs_norm.scale,
            };
            for x in xs {
                let (head, rest) = body
                    .split_first_chunk_mut::<4>()
                    .ok_or(BundleError::BufferTooSmall)?;
                *head = x.to_le_bytes();
                body = rest;
            }
        }
        let crc = CRC.checksum(&buf[..content]);
        buf.get_mut(content..content + 4)
            .ok_or(BundleError::BufferTooSmall)?
            .copy_from_slice(&crc.to_le_bytes());
        Ok(content + 4)
    }

    /// Reads only the header of a blob (magic, version and postcard decoding checked).
    pub fn peek_header(bytes: &[u8]) -> Result<(BundleHeader, usize), BundleError> {
        let magic = bytes.get(..4).ok_or(BundleError::Truncated)?;
        if magic != MAGIC {
            return Err(BundleError::BadMagic);
        }
        let malformed = |e| match e {
            postcard::Error::DeserializeUnexpectedEnd => BundleError::Truncated,
            _ => BundleError::Malformed,
        };
        let ((_, version), _) =
            postcard::take_from_bytes::<([u8; 4], u16)>(bytes).map_err(malformed)?;
        let (header, rest) = match version {
            4 => {
                let (h, rest) = postcard::take_from_bytes::<HeaderV4>(bytes).map_err(malformed)?;
                let head = BundleHeader {
                    context: h.context,
                    ..h.head
                };
                (head, rest)
            }
            3 => postcard::take_from_bytes::<BundleHeader>(bytes).map_err(malformed)?,
            2 => {
                let (h, rest) = postcard::take_from_bytes::<HeaderV2>(bytes).map_err(malformed)?;
                (h.v1.with_form(h.form), rest)
            }
            1 => {
                let (h, rest) = postcard::take_from_bytes::<HeaderV1>(bytes).map_err(malformed)?;
                (h.with_form(FlowForm::REFERENCE), rest)
            }
            found => return Err(BundleError::UnsupportedVersion { found }),
        };
        Ok((header, bytes.len() - rest.len()))
    }

    /// The checks of every decoder, in order: the header ([`peek_header`](Self::peek_header)),
    /// the length, the CRC, the context's layout, the dimensions, the hyperparameters, the
    /// form and the context's range; returns the header and the body, whose length is then
    /// [`BODY_LEN`](Self::BODY_LEN).
    fn check_frame(bytes: &[u8]) -> Result<(BundleHeader, &[u8]), BundleError> {
        let (header, head_len) = Self::peek_header(bytes)?;
        let body_len = header.body_len as usize;
        let content = head_len
            .checked_add(body_len)
            .ok_or(BundleError::Truncated)?;
        let total = content.checked_add(4).ok_or(BundleError::Truncated)?;
        if bytes.len() < total {
            return Err(BundleError::Truncated);
        }
        if bytes.len() > total {
            let extra = u32::try_from(bytes.len() - total).unwrap_or(u32::MAX);
            return Err(BundleError::TrailingBytes { extra });
        }
        let mut stored = [0u8; 4];
        stored.copy_from_slice(&bytes[content..total]);
        let stored = u32::from_le_bytes(stored);
        let computed = CRC.checksum(&bytes[..content]);
        if stored != computed {
            return Err(BundleError::CrcMismatch { stored, computed });
        }
        // Before the dimensions: a conditioned blob also has another state width, and the
        // context is what the caller needs to hear about.
        Self::check_context(header.context.map(|c| c.layout))?;
        if header.dims != Self::DIMS {
            return Err(BundleError::DimensionMismatch {
                expected: Self::DIMS,
                found: header.dims,
            });
        }
        if body_len != Self::BODY_LEN
            || !header.sampler.is_valid()
            || header.form.check().is_err()
            || header.context.is_some_and(|c| !c.is_valid())
        {
            return Err(BundleError::Malformed);
        }
        if !header.form.runs_with_retrieval_width(HR) {
            return Err(BundleError::NeedsRetrieval);
        }
        Ok((header, &bytes[head_len..content]))
    }

    /// Decodes and validates a blob written by [`encode`](Self::encode).
    pub fn decode(bytes: &[u8]) -> Result<Self, BundleError> {
        let mut flow = FlowNet::zeroed();
        let mut retrieval = RetrievalNet::zeroed();
        let meta = Self::decode_into(bytes, &mut flow, &mut retrieval, Target::Both)?;
        Ok(Self {
            sampler: meta.sampler,
            form: meta.form,
            flow,
            retrieval,
            obs_norm: meta.obs_norm,
            context: meta.context,
        })
    }

    /// [`decode`](Self::decode) into the caller's networks, in place (no copy of the weights
    /// on the stack: a device loads into its static networks), writing the networks `target`
    /// names; returns the rest of the bundle. Same checks and errors as `decode`, except that
    /// [`Target::RetrievalOnly`] does not read the flow network's weights (so a non-finite
    /// one there passes). On an error the networks may be partly written.
    pub fn decode_into(
        bytes: &[u8],
        flow: &mut FlowNet<f32, S, A, H>,
        retrieval: &mut RetrievalNet<f32, S, A, HR>,
        target: Target,
    ) -> Result<BundleMeta<S>, BundleError> {
        let (header, body) = Self::check_frame(bytes)?;
        let mut r = F32Reader { bytes: body };
        let mut obs_norm = ObsNorm::IDENTITY;
        for part in body_layout::<S, A, H, HR>() {
            match (part, target) {
                (Part::Flow(i), Target::Both) => r.fill(flow.block_mut(i))?,
                (Part::Flow(i), Target::RetrievalOnly) => r.skip(flow.block(i).len())?,
                (Part::Retrieval(i), _) => r.fill(retrieval.block_mut(i))?,
                (Part::Mean, _) => r.fill(&mut obs_norm.mean)?,
                (Part::Scale, _) => r.fill(&mut obs_norm.scale)?,
            }
        }
        Ok(BundleMeta {
            sampler: header.sampler,
            form: header.form,
            obs_norm,
            context: header.context,
        })
    }
}
