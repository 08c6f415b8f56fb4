//! The input generator of the blob fuzzer (`tests/fuzz_blob.rs`): seeded, deterministic,
//! no dependencies beyond the workspace's. Case `i` of seed `s` draws from
//! `SplitMix64::new(s).fork(i)` only, so any case replays on its own.
//!
//! It is written against the public bundle API (`encode`, `peek_header`, `BundleHeader`,
//! `BODY_LEN`, `MAX_ENCODED_LEN`), so a format change (a new header field, a new version)
//! needs at most a new [`Layout`]. The header layouts are the harness's own structs, not the
//! loader's, so a loader that misreads a layout disagrees with them.
//!
//! Everything that builds bundles is generic over the bundle type `PolicyBundle<S, A, H, HR>`
//! (the fuzzer runs the device type, whatever its dimensions, and a twin of another `HR`),
//! and nothing assumes the checked-in blobs match it.

#![allow(dead_code)] // each test file uses a part

use faultflow_core::bundle::{BundleHeader, ContextInfo, FORMAT_VERSION, ObsNorm, SamplerParams};
use faultflow_core::context::{CTX, LAYOUT};
use faultflow_core::device::BLOB_BUDGET;
use faultflow_core::{
    BundleError, DeviceBundle, FlowForm, FlowNet, Params, PolicyBundle, RetrievalNet, SampleMode,
    SplitMix64,
};
use serde::Serialize;

/// The checked-in version-1 blob (reference form, H = HR = 32).
pub const BLOB_V1: &[u8] = include_bytes!("../../../blobs/reacher-h32.ffpb");
/// The checked-in version-2 blob (log-flow form, H = HR = 32).
pub const BLOB_V2: &[u8] = include_bytes!("../../../blobs/reacher-h32-log.ffpb");
/// Blobs checked in later, used when present (read at run time: a missing file is skipped).
pub const LATER_BLOBS: [&str; 1] = ["reacher-h56-log.ffpb"];

/// The checked-in blobs: [`BLOB_V1`], [`BLOB_V2`] and those of [`LATER_BLOBS`] that exist, by
/// file name.
pub fn checked_in_blobs() -> Vec<(&'static str, Vec<u8>)> {
    let mut v = vec![
        ("reacher-h32.ffpb", BLOB_V1.to_vec()),
        ("reacher-h32-log.ffpb", BLOB_V2.to_vec()),
    ];
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../blobs");
    for name in LATER_BLOBS {
        let path = dir.join(name);
        match std::fs::read(&path) {
            Ok(bytes) => v.push((name, bytes)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => panic!("{}: {e}", path.display()),
        }
    }
    v
}

// Slice-by-16: the same CRC as the loaders' (which the tests check), faster to compute.
const CRC: crc::Crc<u32, crc::Table<16>> = crc::Crc::<u32, crc::Table<16>>::new(&crc::CRC_32_ISCSI);

/// The CRC-32/ISCSI of the format.
pub fn crc(bytes: &[u8]) -> u32 {
    CRC.checksum(bytes)
}

/// Bytes worth trying (varint continuation bits, sign bits, all ones).
pub const INTERESTING_BYTES: [u8; 10] =
    [0x00, 0xFF, 0x7F, 0x80, 0x01, 0xFE, 0x81, 0x40, 0xC0, 0x02];

/// `f32` bit patterns worth trying: NaNs (quiet, signalling, negative), infinities, the
/// extremes, subnormals, signed zeros.
pub const INTERESTING_F32: [u32; 18] = [
    0x7FC0_0000, // quiet NaN
    0x7F80_0001, // signalling NaN
    0xFFC0_0000, // negative NaN
    0x7FFF_FFFF, // NaN, all mantissa bits
    0x7F80_0000, // +inf
    0xFF80_0000, // −inf
    0x7F7F_FFFF, // f32::MAX
    0xFF7F_FFFF, // f32::MIN
    0x0080_0000, // MIN_POSITIVE
    0x0000_0001, // smallest subnormal
    0x8000_0001, // negative subnormal
    0x0000_0000, // +0
    0x8000_0000, // −0
    0x3F80_0000, // 1
    0xBF80_0000, // −1
    0x3400_0000, // EPSILON
    0x7149_F2CA, // 1e30
    0xF149_F2CA, // −1e30
];

/// `u32` values worth trying for counts, lengths and dimensions (varint width edges), or one
/// within 4 of `near`.
pub fn interesting_u32(rng: &mut SplitMix64, near: u32) -> u32 {
    let body = near;
    const FIXED: [u32; 20] = [
        0,
        1,
        2,
        10,
        16,
        32,
        64,
        0x7F,
        0x80,
        0xFF,
        0x100,
        0x3FFF,
        0x4000,
        0xFFFF,
        0x1_0000,
        0x1F_FFFF,
        0x20_0000,
        0x7FFF_FFFF,
        0x8000_0000,
        u32::MAX,
    ];
    match rng.below(4) {
        0 => body.wrapping_add(rng.below(9) as u32).wrapping_sub(4),
        1 => rng.next() as u32,
        _ => FIXED[rng.below(FIXED.len() as u64) as usize],
    }
}

/// An `f32` worth trying: an interesting pattern, a random bit pattern or an ordinary value.
pub fn interesting_f32(rng: &mut SplitMix64) -> f32 {
    match rng.below(4) {
        0 | 1 => f32::from_bits(INTERESTING_F32[rng.below(INTERESTING_F32.len() as u64) as usize]),
        2 => f32::from_bits(rng.next() as u32),
        _ => (rng.uniform(-4.0, 4.0)) as f32,
    }
}

fn chance(rng: &mut SplitMix64, num: u64, den: u64) -> bool {
    rng.below(den) < num
}

fn pick<'a, T>(rng: &mut SplitMix64, xs: &'a [T]) -> &'a T {
    &xs[rng.below(xs.len() as u64) as usize]
}

/// Random bytes.
pub fn random_bytes(rng: &mut SplitMix64, len: usize) -> Vec<u8> {
    let mut v = Vec::with_capacity(len + 8);
    while v.len() < len {
        v.extend_from_slice(&rng.next().to_le_bytes());
    }
    v.truncate(len);
    v
}

// ---------------------------------------------------------------------------------------
// Headers

/// The header layouts this harness can write.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// Version 1: three dimensions (both networks `hidden` wide), no flow form.
    V1,
    /// Version 2: three dimensions and the flow form.
    V2,
    /// Version 3 ([`BundleHeader`]'s own serde form): four dimensions (`retrieval_hidden`
    /// too).
    V3,
    /// Version 4: version 3's, then the context (`Option<ContextInfo>`).
    V4,
}

impl Layout {
    /// All layouts, oldest first.
    pub const ALL: [Layout; 4] = [Layout::V1, Layout::V2, Layout::V3, Layout::V4];
}

/// Dimensions of versions 1 and 2.
#[derive(Serialize)]
struct DimsV1 {
    state: u32,
    action: u32,
    hidden: u32,
}

/// Dimensions of version 3.
#[derive(Serialize)]
struct DimsV3 {
    state: u32,
    action: u32,
    hidden: u32,
    retrieval_hidden: u32,
}

#[derive(Serialize)]
struct HeaderV1 {
    magic: [u8; 4],
    version: u16,
    dims: DimsV1,
    body_len: u32,
    sampler: SamplerParams,
}

#[derive(Serialize)]
struct HeaderV2 {
    magic: [u8; 4],
    version: u16,
    dims: DimsV1,
    body_len: u32,
    sampler: SamplerParams,
    form: FlowForm,
}

#[derive(Serialize)]
struct HeaderV3 {
    magic: [u8; 4],
    version: u16,
    dims: DimsV3,
    body_len: u32,
    sampler: SamplerParams,
    form: FlowForm,
}

#[derive(Serialize)]
struct HeaderV4 {
    magic: [u8; 4],
    version: u16,
    dims: DimsV3,
    body_len: u32,
    sampler: SamplerParams,
    form: FlowForm,
    context: Option<ContextInfo>,
}

/// Serialises `h` in `layout` (whatever `h.version` says; V1 drops the form, V1 and V2 drop
/// `retrieval_hidden`, all but V4 the context).
pub fn encode_header(h: &BundleHeader, layout: Layout) -> Vec<u8> {
    let mut buf = [0u8; 256];
    let d = h.dims;
    let dims_v3 = DimsV3 {
        state: d.state,
        action: d.action,
        hidden: d.hidden,
        retrieval_hidden: d.retrieval_hidden,
    };
    let dims_v1 = DimsV1 {
        state: d.state,
        action: d.action,
        hidden: d.hidden,
    };
    let n = match layout {
        Layout::V1 => postcard::to_slice(
            &HeaderV1 {
                magic: h.magic,
                version: h.version,
                dims: dims_v1,
                body_len: h.body_len,
                sampler: h.sampler,
            },
            &mut buf,
        ),
        Layout::V2 => postcard::to_slice(
            &HeaderV2 {
                magic: h.magic,
                version: h.version,
                dims: dims_v1,
                body_len: h.body_len,
                sampler: h.sampler,
                form: h.form,
            },
            &mut buf,
        ),
        Layout::V3 => postcard::to_slice(
            &HeaderV3 {
                magic: h.magic,
                version: h.version,
                dims: dims_v3,
                body_len: h.body_len,
                sampler: h.sampler,
                form: h.form,
            },
            &mut buf,
        ),
        Layout::V4 => postcard::to_slice(
            &HeaderV4 {
                magic: h.magic,
                version: h.version,
                dims: dims_v3,
                body_len: h.body_len,
                sampler: h.sampler,
                form: h.form,
                context: h.context,
            },
            &mut buf,
        ),
    }
    .expect("header fits")
    .len();
    buf[..n].to_vec()
}

/// The layout the loaders read a header of `version` in (any other version is refused, and
/// this build writes it as version 3 would be).
pub fn layout_of(version: u16) -> Layout {
    match version {
        1 => Layout::V1,
        2 => Layout::V2,
        4 => Layout::V4,
        _ => Layout::V3,
    }
}

/// A context worth trying in a header: none, this build's layout with a valid or an invalid
/// range, or another layout.
pub fn random_context(rng: &mut SplitMix64) -> Option<ContextInfo> {
    let mut c = ContextInfo::WIDEST;
    match rng.below(5) {
        0 => return None,
        1 => {}
        2 => c.layout = interesting_u32(rng, LAYOUT as u32) as u16,
        _ => {
            let i = rng.below(CTX as u64) as usize;
            let j = rng.below(2) as usize;
            c.bounds[i][j] = if chance(rng, 1, 2) {
                interesting_f32(rng)
            } else {
                // Inside BOUNDS, maybe inverted.
                c.bounds[i][1 - j]
            };
        }
    }
    Some(c)
}

/// The header of `blob` as `peek_header` reads it (the same for every bundle type).
pub fn peek(blob: &[u8]) -> Result<(BundleHeader, usize), BundleError> {
    DeviceBundle::peek_header(blob)
}

/// Writes the trailing CRC over everything before it (no-op below 4 bytes).
pub fn fix_crc(v: &mut [u8]) {
    if v.len() >= 4 {
        let n = v.len() - 4;
        let c = crc(&v[..n]);
        v[n..].copy_from_slice(&c.to_le_bytes());
    }
}

/// If the header parses, rewrites its `body_len` to what actually follows it (minus the
/// CRC), re-serialising the header in the layout it was read in. Returns whether it parsed.
pub fn fix_body_len(v: &mut Vec<u8>) -> bool {
    let Ok((mut h, head_len)) = peek(v) else {
        return false;
    };
    let rest = v.len() - head_len;
    if rest < 4 {
        return true;
    }
    let body = (rest - 4) as u32;
    if h.body_len != body {
        h.body_len = body;
        let head = encode_header(&h, layout_of(h.version));
        v.splice(..head_len, head);
    }
    true
}

/// Assembles `header | body | CRC` (the CRC over header and body).
pub fn assemble(header: &[u8], body: &[u8]) -> Vec<u8> {
    let mut v = Vec::with_capacity(header.len() + body.len() + 4);
    v.extend_from_slice(header);
    v.extend_from_slice(body);
    v.extend_from_slice(&crc(&v).to_le_bytes());
    v
}

// ---------------------------------------------------------------------------------------
// Bundles

/// Random sampler parameters: usually sane, sometimes edge values.
pub fn random_sampler(rng: &mut SplitMix64) -> SamplerParams {
    let mut s = SamplerParams::DEFAULT;
    if chance(rng, 1, 2) {
        let lo = -(rng.uniform(0.0, 3.0) as f32);
        s.action_low = lo;
        s.action_high = lo + rng.uniform(0.0, 4.0) as f32;
    }
    s.explore_candidates = 1 + rng.below(512) as u32;
    s.eval_candidates = 1 + rng.below(512) as u32;
    s.mode = if chance(rng, 1, 2) {
        SampleMode::Argmax
    } else {
        SampleMode::Proportional
    };
    s.flow_actions = rng.below(64) as u32;
    s.reward_shift = rng.uniform(-2.0, 2.0) as f32;
    if chance(rng, 1, 4) {
        edit_sampler(rng, &mut s);
    }
    s
}

/// One field of `s` set to an edge value.
pub fn edit_sampler(rng: &mut SplitMix64, s: &mut SamplerParams) {
    match rng.below(8) {
        7 => {
            // A box symmetric about 0 of an edge half-width (its width may overflow).
            let x = interesting_f32(rng).abs();
            s.action_low = -x;
            s.action_high = x;
        }
        0 => s.action_low = interesting_f32(rng),
        1 => s.action_high = interesting_f32(rng),
        2 => s.explore_candidates = interesting_u32(rng, s.explore_candidates),
        3 => s.eval_candidates = interesting_u32(rng, s.eval_candidates),
        4 => {
            s.mode = if s.mode == SampleMode::Argmax {
                SampleMode::Proportional
            } else {
                SampleMode::Argmax
            }
        }
        5 => s.flow_actions = interesting_u32(rng, s.flow_actions),
        _ => s.reward_shift = interesting_f32(rng),
    }
}

/// A random flow form: usually consistent, sometimes not.
pub fn random_form(rng: &mut SplitMix64) -> FlowForm {
    let mut f = if chance(rng, 1, 2) {
        FlowForm::REFERENCE
    } else {
        FlowForm::LOG_RESIDUAL
    };
    if chance(rng, 1, 2) {
        f.step_beta = rng.uniform(0.0, 40.0) as f32;
        f.terminal_beta = rng.uniform(0.0, 40.0) as f32;
        f.flow_scale = rng.uniform(0.01, 10.0) as f32;
        f.time_feature = chance(rng, 1, 2);
    }
    if chance(rng, 1, 4) {
        edit_form(rng, &mut f);
    }
    f
}

/// One field of `f` set to an edge value (or a flag flipped).
pub fn edit_form(rng: &mut SplitMix64, f: &mut FlowForm) {
    match rng.below(7) {
        0 => f.log_flow = !f.log_flow,
        1 => f.residual = !f.residual,
        2 => f.observed_parent = !f.observed_parent,
        3 => f.time_feature = !f.time_feature,
        4 => f.step_beta = interesting_f32(rng),
        5 => f.terminal_beta = interesting_f32(rng),
        _ => f.flow_scale = interesting_f32(rng),
    }
}

/// Every `f32` of the networks, block by block.
pub fn for_each_weight<const S: usize, const A: usize, const H: usize, const HR: usize>(
    b: &mut PolicyBundle<S, A, H, HR>,
    mut f: impl FnMut(&mut f32),
) {
    for i in 0..FlowNet::<f32, S, A, H>::BLOCKS {
        b.flow.block_mut(i).iter_mut().for_each(&mut f);
    }
    for i in 0..RetrievalNet::<f32, S, A, HR>::BLOCKS {
        b.retrieval.block_mut(i).iter_mut().for_each(&mut f);
    }
    b.obs_norm.mean.iter_mut().for_each(&mut f);
    b.obs_norm.scale.iter_mut().for_each(&mut f);
}

/// A freshly built bundle: initialised networks, random normalisation, random sampler and
/// form; with `hostile`, weights of every magnitude and now and then a NaN or infinity.
pub fn random_bundle<const S: usize, const A: usize, const H: usize, const HR: usize>(
    rng: &mut SplitMix64,
    hostile: bool,
) -> Box<PolicyBundle<S, A, H, HR>> {
    let mut b = Box::new(PolicyBundle {
        sampler: random_sampler(rng),
        form: random_form(rng),
        flow: FlowNet::zeroed(),
        retrieval: RetrievalNet::zeroed(),
        obs_norm: ObsNorm::IDENTITY,
        context: None,
    });
    let mut init = rng.fork(1);
    b.flow.init(&mut init);
    b.retrieval.init(&mut init);
    for (m, s) in b.obs_norm.mean.iter_mut().zip(&mut b.obs_norm.scale) {
        *m = rng.uniform(-1.0, 1.0) as f32;
        *s = rng.uniform(0.1, 10.0) as f32;
    }
    if hostile {
        // Per weight: 1 in `rate` gets an edge pattern (a NaN or infinity among them).
        let rate = [8u64, 500, 20_000, 1_000_000][rng.below(4) as usize];
        let mut r = rng.fork(2);
        for_each_weight(&mut b, |w| {
            if r.below(rate) == 0 {
                *w = interesting_f32(&mut r);
            }
        });
    }
    b
}

/// Whether [`PolicyBundle::encode`] must refuse `b` (`NeedsRetrieval`: no retrieval network,
/// and a form that reads retrieved parents).
pub fn encode_refuses<const S: usize, const A: usize, const H: usize, const HR: usize>(
    b: &PolicyBundle<S, A, H, HR>,
) -> bool {
    HR == 0 && !b.form.observed_parent
}

/// `b` encoded (it must be encodable).
pub fn encode<const S: usize, const A: usize, const H: usize, const HR: usize>(
    b: &PolicyBundle<S, A, H, HR>,
) -> Vec<u8> {
    let mut buf = vec![0u8; PolicyBundle::<S, A, H, HR>::MAX_ENCODED_LEN];
    let n = b.encode(&mut buf).expect("encode");
    buf.truncate(n);
    buf
}

/// `b` as a blob even where `encode` refuses it: encoded with an observed-parent form, then
/// the header rewritten (version 3) with `b`'s own form and the CRC fixed. Also returns
/// `encode`'s verdict on `b` itself.
pub fn encode_forced<const S: usize, const A: usize, const H: usize, const HR: usize>(
    b: &PolicyBundle<S, A, H, HR>,
) -> (Vec<u8>, Result<(), BundleError>) {
    let mut buf = vec![0u8; PolicyBundle::<S, A, H, HR>::MAX_ENCODED_LEN];
    let verdict = b.encode(&mut buf).map(|n| buf.truncate(n));
    if verdict.is_ok() {
        return (buf, Ok(()));
    }
    let mut c = b.clone();
    c.form.observed_parent = true;
    let v = encode(&c);
    let (mut h, head_len) = peek(&v).expect("own header");
    h.form = b.form;
    let out = assemble(&encode_header(&h, Layout::V3), &v[head_len..v.len() - 4]);
    (out, verdict.map(|_| ()))
}

/// A valid blob of the given dimensions (a retrieval-free one with an observed-parent form).
pub fn blob_of<const S: usize, const A: usize, const H: usize, const HR: usize>(
    rng: &mut SplitMix64,
) -> Vec<u8> {
    let mut b = Box::new(PolicyBundle::<S, A, H, HR> {
        sampler: random_sampler(rng),
        form: random_form(rng),
        flow: FlowNet::zeroed(),
        retrieval: RetrievalNet::zeroed(),
        obs_norm: ObsNorm::IDENTITY,
        context: None,
    });
    if encode_refuses(&b) {
        b.form = FlowForm::LOG_RESIDUAL;
    }
    b.flow.init(rng);
    b.retrieval.init(rng);
    encode(&b)
}

/// `blob` (any version this build reads) re-framed in `layout`, with that layout's version,
/// length and CRC valid. Version 1 drops the form, versions 1 and 2 the retrieval width
/// (they are read back as `HR = H`).
pub fn reframe(blob: &[u8], layout: Layout) -> Vec<u8> {
    let (mut h, head_len) = peek(blob).expect("seed header");
    h.version = match layout {
        Layout::V1 => 1,
        Layout::V2 => 2,
        Layout::V3 => 3,
        Layout::V4 => 4,
    };
    let head = encode_header(&h, layout);
    assemble(&head, &blob[head_len..blob.len() - 4])
}

/// `blob` rewritten with a version-1 header.
pub fn as_v1(blob: &[u8]) -> Vec<u8> {
    reframe(blob, Layout::V1)
}

/// `blob` rewritten with a version-2 header.
pub fn as_v2(blob: &[u8]) -> Vec<u8> {
    reframe(blob, Layout::V2)
}

/// The seed corpus for bundle type `PolicyBundle<S, A, H, HR>`: the checked-in blobs (they
/// need not match it), fresh encodings of the type (sane and hostile), version-1 and
/// version-2 re-framings of them (loadable only when `HR = H`), and valid blobs of other
/// dimensions (among them the same `S, A, H` with another `HR`).
pub fn seed_pool<const S: usize, const A: usize, const H: usize, const HR: usize>(
    seed: u64,
) -> Vec<Vec<u8>> {
    let mut rng = SplitMix64::new(seed).fork(u64::MAX);
    let mut pool: Vec<Vec<u8>> = checked_in_blobs().into_iter().map(|(_, b)| b).collect();
    let first_fresh = pool.len();
    for i in 0..6 {
        let mut b = random_bundle::<S, A, H, HR>(&mut rng, false);
        // Seeds should mostly be valid, so that mutations start from a loadable blob.
        if i < 4 {
            b.sampler = SamplerParams::DEFAULT;
            b.form = match (i % 2, HR) {
                (0, 0) => FlowForm {
                    residual: false,
                    ..FlowForm::LOG_RESIDUAL
                },
                (0, _) => FlowForm::REFERENCE,
                _ => FlowForm::LOG_RESIDUAL,
            };
        }
        if encode_refuses(&b) {
            b.form.observed_parent = true;
        }
        pool.push(encode(&b));
    }
    let mut hostile = random_bundle::<S, A, H, HR>(&mut rng, true);
    if encode_refuses(&hostile) {
        hostile.form.observed_parent = true;
    }
    pool.push(encode(&hostile));
    let fresh = pool[first_fresh].clone();
    let fresh_log = pool[first_fresh + 1].clone();
    pool.push(as_v1(&fresh));
    pool.push(as_v2(&fresh_log));
    pool.push(as_v1(BLOB_V2));
    pool.push(blob_of::<10, 2, 16, 16>(&mut rng));
    pool.push(blob_of::<4, 1, 8, 8>(&mut rng));
    pool.push(blob_of::<4, 1, 8, 0>(&mut rng));
    // The same networks but for the retrieval width.
    if HR == 0 {
        pool.push(blob_of::<S, A, H, H>(&mut rng));
    } else {
        pool.push(blob_of::<S, A, H, 0>(&mut rng));
    }
    for v in &pool {
        peek(v).expect("every seed's header parses");
    }
    pool
}

// ---------------------------------------------------------------------------------------
// Mutations

/// What one case was made of (for the histogram and the failure report).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Class {
    /// Byte-level mutations of a seed, the CRC left as it falls.
    Raw,
    /// Byte-level mutations of a seed, then the header's body length and the CRC rewritten,
    /// so the mutation reaches the checks behind the CRC.
    Fixed,
    /// A seed's header re-serialised with edited fields (version, dimensions, lengths,
    /// sampler, form), the body kept or resized, then length and CRC usually fixed.
    Header,
    /// A seed's header with a random body (mostly finite floats) and a valid CRC.
    Body,
    /// A freshly encoded random bundle, not mutated.
    Fresh,
    /// Random bytes of random length (`0..=2×` the blob size).
    Random,
    /// Random bytes behind the magic and a version varint.
    RandomMagic,
}

impl Class {
    /// All classes, in histogram order.
    pub const ALL: [Class; 7] = [
        Class::Raw,
        Class::Fixed,
        Class::Header,
        Class::Body,
        Class::Fresh,
        Class::Random,
        Class::RandomMagic,
    ];
}

/// One generated input for bundle type `PolicyBundle<S, A, H, HR>`.
pub struct Case<const S: usize, const A: usize, const H: usize, const HR: usize> {
    /// How it was made.
    pub class: Class,
    /// Its bytes.
    pub bytes: Vec<u8>,
    /// For [`Class::Fresh`]: the bundle the bytes hold, and what `encode` said of it
    /// (refused ones are written by [`encode_forced`]).
    pub fresh: Option<(Box<PolicyBundle<S, A, H, HR>>, Result<(), BundleError>)>,
    /// The operations applied, in order (for the report).
    pub ops: Vec<&'static str>,
}

/// Where a seed's header ends (the seeds all parse).
fn head_len(v: &[u8]) -> usize {
    peek(v).map(|(_, n)| n).unwrap_or(0)
}

/// One random byte-level mutation of `v`; `head` biases positions into the header.
fn mutate(rng: &mut SplitMix64, v: &mut Vec<u8>, pool: &[Vec<u8>], head: usize) -> &'static str {
    let pos = |rng: &mut SplitMix64, len: usize| -> usize {
        if len == 0 {
            0
        } else if head > 0 && chance(rng, 1, 3) {
            rng.below(head.min(len) as u64) as usize
        } else {
            rng.below(len as u64) as usize
        }
    };
    match rng.below(12) {
        0 | 1 => {
            for _ in 0..1 + rng.below(8) {
                if !v.is_empty() {
                    let p = pos(rng, v.len());
                    v[p] ^= 1 << rng.below(8);
                }
            }
            "bit flips"
        }
        2 => {
            if !v.is_empty() {
                let p = pos(rng, v.len());
                v[p] = *pick(rng, &INTERESTING_BYTES);
            }
            "byte set"
        }
        3 => {
            // An edge f32 pattern on a body float boundary (or anywhere).
            let len = v.len();
            if len >= 4 {
                let p = if chance(rng, 3, 4) && head + 8 <= len {
                    head + 4 * rng.below(((len - head - 4) / 4) as u64) as usize
                } else {
                    rng.below((len - 3) as u64) as usize
                };
                let x = *pick(rng, &INTERESTING_F32);
                v[p..p + 4].copy_from_slice(&x.to_le_bytes());
            }
            "f32 set"
        }
        4 => {
            let n = rng.below(v.len() as u64 + 1) as usize;
            v.truncate(n);
            "truncate"
        }
        5 => {
            let n = match rng.below(8) {
                0 => rng.below(2 * BLOB_V2.len() as u64) as usize,
                1 => BLOB_BUDGET + 1 - v.len().min(BLOB_BUDGET),
                _ => 1 + rng.below(16) as usize,
            };
            if chance(rng, 1, 2) {
                v.resize(v.len() + n, 0);
            } else {
                v.extend(random_bytes(rng, n));
            }
            "extend"
        }
        6 => {
            let p = pos(rng, v.len() + 1).min(v.len());
            let cap = if chance(rng, 1, 2) { 4 } else { 64 };
            let n = 1 + rng.below(cap) as usize;
            let ins = random_bytes(rng, n);
            v.splice(p..p, ins);
            "insert"
        }
        7 => {
            if !v.is_empty() {
                let p = pos(rng, v.len());
                let cap = if chance(rng, 1, 2) { 4 } else { 64 };
                let n = (1 + rng.below(cap) as usize).min(v.len() - p);
                v.drain(p..p + n);
            }
            "delete"
        }
        8 => {
            let other = pick(rng, pool);
            let a = rng.below(v.len() as u64 + 1) as usize;
            let b = rng.below(other.len() as u64 + 1) as usize;
            v.truncate(a);
            v.extend_from_slice(&other[b..]);
            "splice"
        }
        9 => {
            // Copy a chunk over another place (same length).
            if v.len() >= 2 {
                let n = 1 + rng.below((v.len() / 2).min(256) as u64) as usize;
                let from = rng.below((v.len() - n + 1) as u64) as usize;
                let to = rng.below((v.len() - n + 1) as u64) as usize;
                v.copy_within(from..from + n, to);
            }
            "copy chunk"
        }
        10 => {
            // A header byte set to an interesting value (varints, bools, enum tags).
            if head > 0 && !v.is_empty() {
                let p = rng.below(head.min(v.len()) as u64) as usize;
                v[p] = if chance(rng, 1, 2) {
                    *pick(rng, &INTERESTING_BYTES)
                } else {
                    rng.next() as u8
                };
            }
            "header byte"
        }
        _ => {
            // A run of random bytes.
            if !v.is_empty() {
                let p = pos(rng, v.len());
                let n = (1 + rng.below(32) as usize).min(v.len() - p);
                let r = random_bytes(rng, n);
                v[p..p + n].copy_from_slice(&r);
            }
            "random run"
        }
    }
}

/// Edits 1–3 header fields of seed `v` and re-serialises it (for type `PolicyBundle<S, A, H,
/// HR>`: some edits aim at its dimensions).
fn edit_header<const S: usize, const A: usize, const H: usize, const HR: usize>(
    rng: &mut SplitMix64,
    v: &[u8],
    ops: &mut Vec<&'static str>,
) -> Vec<u8> {
    let dims = PolicyBundle::<S, A, H, HR>::DIMS;
    let body_len = PolicyBundle::<S, A, H, HR>::BODY_LEN;
    let (mut h, head_len) = peek(v).expect("seed header");
    let mut layout = layout_of(h.version);
    let mut body = v[head_len..v.len() - 4].to_vec();
    for _ in 0..1 + rng.below(3) {
        match rng.below(12) {
            0 => {
                h.version = match rng.below(7) {
                    0 => 0,
                    1 => 1,
                    2 => 2,
                    3 => FORMAT_VERSION,
                    4 => FORMAT_VERSION + 1,
                    5 => u16::MAX,
                    _ => rng.next() as u16,
                };
                // Usually in the layout of the version (else a layout confusion).
                if chance(rng, 1, 2) {
                    layout = layout_of(h.version);
                }
                ops.push("version");
            }
            1 => {
                // Another of the three layouts (the version left as it is).
                let others: Vec<Layout> =
                    Layout::ALL.into_iter().filter(|l| *l != layout).collect();
                layout = *pick(rng, &others);
                ops.push("layout");
            }
            2 => {
                let d = &mut h.dims;
                let f = match rng.below(4) {
                    0 => &mut d.state,
                    1 => &mut d.action,
                    2 => &mut d.hidden,
                    _ => &mut d.retrieval_hidden,
                };
                *f = if chance(rng, 1, 2) {
                    f.wrapping_add(rng.below(3) as u32).wrapping_sub(1)
                } else {
                    interesting_u32(rng, *f)
                };
                ops.push("dims");
            }
            3 => {
                // The retrieval width: none, the flow width, the type's, or another.
                let hidden = h.dims.hidden;
                h.dims.retrieval_hidden = match rng.below(5) {
                    0 | 1 => 0,
                    2 => hidden,
                    3 => dims.retrieval_hidden,
                    _ => interesting_u32(rng, hidden),
                };
                if chance(rng, 1, 2) {
                    layout = Layout::V3;
                    h.version = 3;
                }
                ops.push("retrieval_hidden");
            }
            4 => {
                // No retrieval network, with or without the observed-parent form it needs.
                h.dims.retrieval_hidden = 0;
                h.form.observed_parent = chance(rng, 1, 2);
                if chance(rng, 3, 4) {
                    h.form.log_flow = true;
                }
                layout = Layout::V3;
                h.version = 3;
                ops.push("HR 0 + observed parent");
            }
            5 => {
                h.body_len = interesting_u32(rng, body_len as u32);
                ops.push("body_len");
            }
            6 | 7 => {
                edit_sampler(rng, &mut h.sampler);
                ops.push("sampler");
            }
            8 | 9 => {
                edit_form(rng, &mut h.form);
                ops.push("form");
            }
            10 => {
                // A context, in version 4's layout (else a layout confusion).
                h.context = random_context(rng);
                if chance(rng, 3, 4) {
                    layout = Layout::V4;
                    h.version = 4;
                }
                ops.push("context");
            }
            _ => {
                h.magic[rng.below(4) as usize] ^= 1 << rng.below(8);
                ops.push("magic");
            }
        }
    }
    if h.dims == dims && body.len() != body_len && chance(rng, 3, 4) {
        // The header now claims the type's dimensions: the body cut or padded to fit, so
        // the blob reaches the checks behind the dimensions.
        body.resize(body_len, 0);
        ops.push("body fit");
    } else if chance(rng, 1, 4) {
        // Body resized (as for other dimensions), cut or grown.
        let n = rng.below(body.len() as u64 + 64) as usize;
        body.resize(n, 0);
        ops.push("body resized");
    }
    let mut out = assemble(&encode_header(&h, layout), &body);
    if chance(rng, 4, 5) {
        fix_body_len(&mut out);
        ops.push("fix len");
    }
    if chance(rng, 19, 20) {
        fix_crc(&mut out);
        ops.push("fix crc");
    }
    out
}

/// Case `index` of the run seeded `seed`, for bundle type `PolicyBundle<S, A, H, HR>` (its
/// seed pool: [`seed_pool`]).
pub fn case<const S: usize, const A: usize, const H: usize, const HR: usize>(
    seed: u64,
    index: u64,
    pool: &[Vec<u8>],
) -> Case<S, A, H, HR> {
    let mut rng = SplitMix64::new(seed).fork(index);
    let mut ops = Vec::new();
    let mut fresh = None;
    let roll = rng.below(100);
    let class = match roll {
        0..20 => Class::Raw,
        20..50 => Class::Fixed,
        50..72 => Class::Header,
        72..77 => Class::Body,
        77..82 => Class::Fresh,
        82..91 => Class::Random,
        _ => Class::RandomMagic,
    };
    let bytes = match class {
        Class::Raw | Class::Fixed => {
            let mut v = pick(&mut rng, pool).clone();
            let head = head_len(&v);
            // 1–4 mutations, geometrically fewer of the many.
            let mut n = 1;
            while n < 4 && chance(&mut rng, 1, 3) {
                n += 1;
            }
            for _ in 0..n {
                ops.push(mutate(&mut rng, &mut v, pool, head));
            }
            if class == Class::Fixed {
                if chance(&mut rng, 9, 10) && fix_body_len(&mut v) {
                    ops.push("fix len");
                }
                fix_crc(&mut v);
                ops.push("fix crc");
            }
            v
        }
        Class::Header => {
            let v = pick(&mut rng, pool).clone();
            edit_header::<S, A, H, HR>(&mut rng, &v, &mut ops)
        }
        Class::Body => {
            let v = pick(&mut rng, pool);
            let (_, head_len) = peek(v).expect("seed header");
            let n = v.len() - 4 - head_len;
            let mut body = Vec::with_capacity(n);
            // Finite floats of a random magnitude; 1 in `rate` an arbitrary bit pattern.
            let rate = [64u64, 4096, u64::MAX][rng.below(3) as usize];
            let scale = 10f64.powi(rng.below(60) as i32 - 30);
            while body.len() + 4 <= n {
                let x = if rng.below(rate) == 0 {
                    f32::from_bits(rng.next() as u32)
                } else {
                    (rng.uniform(-1.0, 1.0) * scale) as f32
                };
                body.extend_from_slice(&x.to_le_bytes());
            }
            body.resize(n, 0);
            ops.push("random body");
            assemble(&v[..head_len], &body)
        }
        Class::Fresh => {
            let hostile = chance(&mut rng, 1, 2);
            let b = random_bundle::<S, A, H, HR>(&mut rng, hostile);
            let (v, verdict) = encode_forced(&b);
            ops.push(if hostile {
                "hostile bundle"
            } else {
                "sane bundle"
            });
            if verdict.is_err() {
                ops.push("encode refused, header forged");
            }
            fresh = Some((b, verdict));
            v
        }
        Class::Random => {
            let len = rng.below(2 * BLOB_V2.len() as u64 + 1) as usize;
            // Short strings are where the header paths are; draw them often.
            let len = if chance(&mut rng, 1, 2) {
                len % 128
            } else {
                len
            };
            ops.push("random");
            random_bytes(&mut rng, len)
        }
        Class::RandomMagic => {
            let len = rng.below(2 * BLOB_V2.len() as u64 + 1) as usize;
            let len = if chance(&mut rng, 1, 2) {
                len % 128
            } else {
                len
            };
            let mut v = b"FFPB".to_vec();
            let version = match rng.below(6) {
                0 => 0,
                1 => 1,
                2 => 2,
                3 => FORMAT_VERSION,
                4 => FORMAT_VERSION + 1,
                _ => rng.next() as u16,
            };
            // The version as postcard writes it (LEB128).
            let mut x = version;
            loop {
                let b = (x & 0x7F) as u8;
                x >>= 7;
                if x == 0 {
                    v.push(b);
                    break;
                }
                v.push(b | 0x80);
            }
            v.extend(random_bytes(&mut rng, len));
            if chance(&mut rng, 1, 2) {
                fix_body_len(&mut v);
                fix_crc(&mut v);
                ops.push("fix len+crc");
            }
            ops.push("magic+version+random");
            v
        }
    };
    Case {
        class,
        bytes,
        fresh,
        ops,
    }
}
