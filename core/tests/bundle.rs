//! The model blob: round trip, every typed error, and a fuzz-style run of random, truncated
//! and bit-flipped blobs through the loader (no panic, always a typed error).

use faultflow_core::bundle::{BundleError, ObsNorm, PolicyBundle, SamplerParams};
use faultflow_core::device::{BLOB_BUDGET, DeviceBundle};
use faultflow_core::{ACT, OBS, SplitMix64};

fn bundle(seed: u64) -> Box<DeviceBundle> {
    let mut rng = SplitMix64::new(seed);
    let mut b = Box::new(DeviceBundle {
        sampler: SamplerParams::DEFAULT,
        form: faultflow_core::FlowForm::REFERENCE,
        flow: faultflow_core::nn::FlowNet::zeroed(),
        retrieval: faultflow_core::nn::RetrievalNet::zeroed(),
        obs_norm: ObsNorm::IDENTITY,
        context: None,
    });
    b.flow.init(&mut rng);
    b.retrieval.init(&mut rng);
    b.obs_norm.mean[3] = 0.25;
    b.obs_norm.scale[9] = 4.0;
    b.sampler.explore_candidates = 128;
    b.form = faultflow_core::FlowForm::LOG_RESIDUAL;
    b
}

fn encode(b: &DeviceBundle) -> Vec<u8> {
    let mut buf = vec![0u8; DeviceBundle::MAX_ENCODED_LEN];
    let n = b.encode(&mut buf).unwrap();
    buf.truncate(n);
    buf
}

#[test]
fn round_trip_and_size() {
    let b = bundle(1);
    let blob = encode(&b);
    let back = DeviceBundle::decode(&blob).unwrap();
    assert_eq!(*b, back);
    println!("device blob: {} bytes (budget {BLOB_BUDGET})", blob.len());
    assert!(blob.len() <= BLOB_BUDGET);
    assert!(
        blob.len() > DeviceBundle::BODY_LEN,
        "header and CRC are present"
    );
    // Encoding is deterministic.
    assert_eq!(blob, encode(&b));
    // Too small a buffer is a typed error.
    let mut small = vec![0u8; blob.len() - 1];
    assert_eq!(b.encode(&mut small), Err(BundleError::BufferTooSmall));
}

#[test]
fn each_error_is_typed() {
    let blob = encode(&bundle(2));
    assert_eq!(DeviceBundle::decode(&[]), Err(BundleError::Truncated));
    let mut bad = blob.clone();
    bad[0] = b'X';
    assert_eq!(DeviceBundle::decode(&bad), Err(BundleError::BadMagic));
    let future = faultflow_core::bundle::FORMAT_VERSION + 1;
    let mut next = blob.clone();
    next[4] = future as u8; // version varint right after the magic
    assert_eq!(
        DeviceBundle::decode(&next),
        Err(BundleError::UnsupportedVersion { found: future })
    );
    let msg = BundleError::UnsupportedVersion { found: future }.to_string();
    assert!(msg.contains("reads 1 to"), "{msg}");
    next[4] = 0;
    assert_eq!(
        DeviceBundle::decode(&next),
        Err(BundleError::UnsupportedVersion { found: 0 })
    );
    assert_eq!(
        DeviceBundle::decode(&blob[..blob.len() - 1]),
        Err(BundleError::Truncated)
    );
    let mut long = blob.clone();
    long.extend_from_slice(&[0, 0, 0]);
    assert_eq!(
        DeviceBundle::decode(&long),
        Err(BundleError::TrailingBytes { extra: 3 })
    );
    let mut flipped = blob.clone();
    let mid = blob.len() / 2;
    flipped[mid] ^= 0x10;
    assert!(matches!(
        DeviceBundle::decode(&flipped),
        Err(BundleError::CrcMismatch { .. })
    ));
    // A valid blob of other dimensions.
    let mut other = PolicyBundle::<OBS, ACT, 16, 16> {
        sampler: SamplerParams::DEFAULT,
        form: faultflow_core::FlowForm::REFERENCE,
        flow: faultflow_core::nn::FlowNet::zeroed(),
        retrieval: faultflow_core::nn::RetrievalNet::zeroed(),
        obs_norm: ObsNorm::IDENTITY,
        context: None,
    };
    other.flow.init(&mut SplitMix64::new(3));
    let mut buf = vec![0u8; PolicyBundle::<OBS, ACT, 16, 16>::MAX_ENCODED_LEN];
    let n = other.encode(&mut buf).unwrap();
    match DeviceBundle::decode(&buf[..n]) {
        Err(BundleError::DimensionMismatch { expected, found }) => {
            assert_eq!(expected.hidden, faultflow_core::device::HIDDEN as u32);
            assert_eq!(found.hidden, 16);
        }
        r => panic!("expected a dimension mismatch, got {r:?}"),
    }
    // Non-finite weights with a valid CRC.
    let mut nan = bundle(4);
    nan.flow.l2.w[3][4] = f32::NAN;
    assert_eq!(
        DeviceBundle::decode(&encode(&nan)),
        Err(BundleError::NonFinite)
    );
    // Every error has a message.
    assert!(BundleError::Truncated.to_string().contains("truncated"));
}

#[test]
fn fuzzed_blobs_never_panic() {
    let blob = encode(&bundle(5));
    let mut rng = SplitMix64::new(6);
    let mut seen = std::collections::BTreeMap::new();
    let mut note = |r: Result<DeviceBundle, BundleError>| {
        let key = match r {
            Ok(_) => "ok",
            Err(BundleError::BadMagic) => "magic",
            Err(BundleError::UnsupportedVersion { .. }) => "version",
            Err(BundleError::DimensionMismatch { .. }) => "dims",
            Err(BundleError::CrcMismatch { .. }) => "crc",
            Err(BundleError::Truncated) => "truncated",
            Err(BundleError::TrailingBytes { .. }) => "trailing",
            Err(BundleError::Malformed) => "malformed",
            Err(BundleError::NonFinite) => "nonfinite",
            Err(BundleError::NeedsRetrieval) => "needs-retrieval",
            Err(BundleError::ContextMismatch { .. }) => "context",
            Err(BundleError::BufferTooSmall) => "buffer",
        };
        *seen.entry(key).or_insert(0u32) += 1;
        key
    };
    // Every truncation.
    for n in 0..blob.len() {
        assert_ne!(
            note(DeviceBundle::decode(&blob[..n])),
            "ok",
            "truncated to {n} bytes decoded"
        );
    }
    // Single and multiple bit flips anywhere.
    for i in 0..3000 {
        let mut b = blob.clone();
        for _ in 0..1 + i % 4 {
            let pos = rng.below(b.len() as u64) as usize;
            b[pos] ^= 1 << rng.below(8);
        }
        if b != blob {
            assert_ne!(
                note(DeviceBundle::decode(&b)),
                "ok",
                "a corrupted blob decoded"
            );
        }
    }
    // Random byte strings, with and without the magic in front.
    for i in 0..3000 {
        let len = rng.below(200) as usize;
        let mut b: Vec<u8> = (0..len).map(|_| rng.below(256) as u8).collect();
        if i % 2 == 0 && b.len() >= 4 {
            b[..4].copy_from_slice(b"FFPB");
        }
        note(DeviceBundle::decode(&b));
    }
    println!("outcomes: {seen:?}");
    assert!(seen.get("crc").copied().unwrap_or(0) > 100);
    assert!(seen.get("truncated").copied().unwrap_or(0) > 100);
}

/// The headers of the older versions, written independently of the loader: versions 1 and
/// 2 have one hidden width for both networks, version 1 no flow form.
mod old {
    use faultflow_core::FlowForm;
    use faultflow_core::bundle::SamplerParams;

    #[derive(serde::Serialize)]
    pub struct DimsV2 {
        pub state: u32,
        pub action: u32,
        pub hidden: u32,
    }

    #[derive(serde::Serialize)]
    pub struct HeaderV1 {
        pub magic: [u8; 4],
        pub version: u16,
        pub dims: DimsV2,
        pub body_len: u32,
        pub sampler: SamplerParams,
    }

    #[derive(serde::Serialize)]
    pub struct HeaderV2 {
        pub magic: [u8; 4],
        pub version: u16,
        pub dims: DimsV2,
        pub body_len: u32,
        pub sampler: SamplerParams,
        pub form: FlowForm,
    }
}

/// `header ++ body of blob ++ CRC`: the blob re-framed with another header.
fn reframe(header: &impl serde::Serialize, blob: &[u8]) -> Vec<u8> {
    let (_, head_len) = DeviceBundle::peek_header(blob).unwrap();
    let mut head = [0u8; 96];
    let mut out = postcard::to_slice(header, &mut head).unwrap().to_vec();
    out.extend_from_slice(&blob[head_len..blob.len() - 4]);
    let crc = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI).checksum(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// A version-1 blob (no flow form in the header) still loads, as the reference form; a
/// version-2 blob loads with its form.
#[test]
fn version_1_and_2_blobs_load() {
    use faultflow_core::FlowForm;
    // Versions 1 and 2 had one width for both networks: a bundle with HR = H.
    type Both = PolicyBundle<OBS, ACT, 16, 16>;
    let make = |seed, form| {
        let mut rng = SplitMix64::new(seed);
        let mut b = Box::new(Both {
            sampler: SamplerParams::DEFAULT,
            form,
            flow: faultflow_core::nn::FlowNet::zeroed(),
            retrieval: faultflow_core::nn::RetrievalNet::zeroed(),
            obs_norm: ObsNorm::IDENTITY,
            context: None,
        });
        b.flow.init(&mut rng);
        b.retrieval.init(&mut rng);
        let mut buf = vec![0u8; Both::MAX_ENCODED_LEN];
        let n = b.encode(&mut buf).unwrap();
        buf.truncate(n);
        (b, buf)
    };
    let (b, v3) = make(8, FlowForm::REFERENCE);
    let (h, _) = Both::peek_header(&v3).unwrap();
    assert_eq!(h.dims.retrieval_hidden, h.dims.hidden);
    let dims = || old::DimsV2 {
        state: h.dims.state,
        action: h.dims.action,
        hidden: h.dims.hidden,
    };
    let v1 = reframe(
        &old::HeaderV1 {
            magic: h.magic,
            version: 1,
            dims: dims(),
            body_len: h.body_len,
            sampler: h.sampler,
        },
        &v3,
    );
    let back = Both::decode(&v1).unwrap();
    assert_eq!(back, *b);
    assert_eq!(back.form, FlowForm::REFERENCE);

    let (b, v3) = make(10, FlowForm::LOG_RESIDUAL);
    let v2 = reframe(
        &old::HeaderV2 {
            magic: h.magic,
            version: 2,
            dims: dims(),
            body_len: h.body_len,
            sampler: b.sampler,
            form: b.form,
        },
        &v3,
    );
    let back = Both::decode(&v2).unwrap();
    assert_eq!(back, *b);
    assert_eq!(Both::peek_header(&v2).unwrap().0.version, 2);
    // An old blob never fits a type without a retrieval network: a dimension error.
    assert!(matches!(
        PolicyBundle::<OBS, ACT, 16, 0>::decode(&v2),
        Err(BundleError::DimensionMismatch { .. })
    ));
}

/// `HR = 0`: a bundle without a retrieval network round-trips in an observed-parent form,
/// is refused (both ways) in a form that reads retrieved parents, and does not load into a
/// type that has one.
#[test]
fn bundles_without_a_retrieval_network() {
    use faultflow_core::FlowForm;
    use faultflow_core::bundle::BundleHeader;
    type NoRetrieval = PolicyBundle<OBS, ACT, 24, 0>;
    let mut b = Box::new(NoRetrieval {
        sampler: SamplerParams::DEFAULT,
        form: FlowForm::LOG_RESIDUAL,
        flow: faultflow_core::nn::FlowNet::zeroed(),
        retrieval: faultflow_core::nn::RetrievalNet::zeroed(),
        obs_norm: ObsNorm::IDENTITY,
        context: None,
    });
    assert!(b.form.observed_parent);
    b.flow.init(&mut SplitMix64::new(11));
    let mut buf = vec![0u8; NoRetrieval::MAX_ENCODED_LEN];
    let n = b.encode(&mut buf).unwrap();
    // The body: the flow network, the retrieval network's constant output (S floats) and
    // the normalisation.
    let flow_params = faultflow_core::nn::FlowNet::<f32, OBS, ACT, 24>::PARAMS;
    assert_eq!(NoRetrieval::BODY_LEN, 4 * (flow_params + OBS + 2 * OBS));
    assert_eq!(*b, NoRetrieval::decode(&buf[..n]).unwrap());
    let (h, _) = NoRetrieval::peek_header(&buf[..n]).unwrap();
    assert_eq!((h.dims.hidden, h.dims.retrieval_hidden), (24, 0));
    match PolicyBundle::<OBS, ACT, 24, 24>::decode(&buf[..n]) {
        Err(BundleError::DimensionMismatch { found, .. }) => assert_eq!(found.retrieval_hidden, 0),
        r => panic!("expected a dimension mismatch, got {r:?}"),
    }
    let mut reference = b.clone();
    reference.form = FlowForm::REFERENCE;
    assert_eq!(reference.encode(&mut buf), Err(BundleError::NeedsRetrieval));
    // The same refusal on decoding: a header that claims a retrieved-parent form.
    let forged = reframe(
        &BundleHeader {
            form: FlowForm {
                observed_parent: false,
                ..FlowForm::LOG_RESIDUAL
            },
            ..h
        },
        &buf[..n],
    );
    assert_eq!(
        NoRetrieval::decode(&forged),
        Err(BundleError::NeedsRetrieval)
    );
}

/// A header whose flow form is inconsistent (residual without log flows) is refused.
#[test]
fn an_inconsistent_form_is_refused() {
    let mut b = bundle(9);
    b.form.log_flow = false;
    assert_eq!(
        DeviceBundle::decode(&encode(&b)),
        Err(BundleError::Malformed)
    );
}

/// An action box whose bounds are finite but whose width `hi − lo` overflows cannot be
/// sampled from (the draw is infinite): the loader refuses it, the sampler too.
#[test]
fn an_action_box_of_infinite_width_is_refused() {
    use faultflow_core::sampler::{ActionBox, SamplerError, SamplerScratch, select_action_in};
    let mut b = bundle(10);
    b.sampler.action_low = -f32::MAX;
    b.sampler.action_high = f32::MAX;
    assert_eq!(
        DeviceBundle::decode(&encode(&b)),
        Err(BundleError::Malformed)
    );
    let wide = ActionBox::<f32, ACT>::uniform(-f32::MAX, f32::MAX);
    assert!(!wide.is_valid());
    assert!(ActionBox::<f32, ACT>::uniform(-f32::MAX / 2.0, f32::MAX / 2.0).is_valid());
    let mut scratch = SamplerScratch::new();
    let r = select_action_in(
        &b.form,
        &b.flow,
        &mut scratch,
        &[0.0; OBS],
        &wide,
        8,
        faultflow_core::SampleMode::Argmax,
        &mut SplitMix64::new(1),
    );
    assert_eq!(r.err(), Some(SamplerError::InvalidActionBox));
    b.sampler.action_low = -f32::MAX / 2.0;
    b.sampler.action_high = f32::MAX / 2.0;
    assert_eq!(DeviceBundle::decode(&encode(&b)).unwrap(), *b);
}

/// The body the encoder writes and the decoders read is the layout postcard gives the
/// networks and the normalisation (the serde structs' fields in order), in which every blob
/// before the shared layout was written; with a retrieval network too.
#[test]
fn the_body_is_postcards_layout_of_the_networks() {
    fn check<const H: usize, const HR: usize>(seed: u64) {
        let mut rng = SplitMix64::new(seed);
        let mut b = Box::new(PolicyBundle::<10, 2, H, HR> {
            sampler: SamplerParams::DEFAULT,
            form: faultflow_core::FlowForm::LOG_RESIDUAL,
            flow: faultflow_core::nn::FlowNet::zeroed(),
            retrieval: faultflow_core::nn::RetrievalNet::zeroed(),
            obs_norm: ObsNorm::IDENTITY,
            context: None,
        });
        b.flow.init(&mut rng);
        b.retrieval.init(&mut rng);
        b.obs_norm.mean[1] = -0.5;
        b.obs_norm.scale[8] = 3.0;
        let mut buf = vec![0u8; PolicyBundle::<10, 2, H, HR>::MAX_ENCODED_LEN];
        let n = b.encode(&mut buf).unwrap();
        let (_, head_len) = PolicyBundle::<10, 2, H, HR>::peek_header(&buf[..n]).unwrap();
        let mut want = vec![0u8; PolicyBundle::<10, 2, H, HR>::BODY_LEN];
        let len = postcard::to_slice(&(&b.flow, &b.retrieval, &b.obs_norm), &mut want)
            .unwrap()
            .len();
        assert_eq!(len, want.len());
        assert_eq!(&buf[head_len..n - 4], &want[..]);
        // An exact-size buffer suffices; one byte less does not.
        assert_eq!(b.encode(&mut vec![0u8; n]), Ok(n));
        assert_eq!(
            b.encode(&mut vec![0u8; n - 1]),
            Err(BundleError::BufferTooSmall)
        );
    }
    check::<8, 8>(1);
    check::<8, 5>(2);
    check::<12, 0>(3);
}

/// A conditioned bundle: the flow network's state is the observation and the context `c`
/// (`CONDITIONED_STATE` inputs), no retrieval network, the range of `c` trained on.
type Conditioned = PolicyBundle<{ faultflow_core::context::CONDITIONED_STATE }, ACT, 16, 0>;

fn conditioned(seed: u64) -> Box<Conditioned> {
    use faultflow_core::bundle::ContextInfo;
    use faultflow_core::context::{BOUNDS, LAYOUT};
    let mut b = Box::new(Conditioned {
        sampler: SamplerParams::DEFAULT,
        form: faultflow_core::FlowForm::LOG_RESIDUAL,
        flow: faultflow_core::nn::FlowNet::zeroed(),
        retrieval: faultflow_core::nn::RetrievalNet::zeroed(),
        obs_norm: ObsNorm::IDENTITY,
        context: Some(ContextInfo {
            layout: LAYOUT,
            bounds: BOUNDS,
        }),
    });
    b.flow.init(&mut SplitMix64::new(seed));
    if let Some(c) = b.context.as_mut() {
        // A trained range narrower than BOUNDS, one component a single point.
        c.bounds[0] = [-1.5, 1.25];
        c.bounds[3] = [0.0, 1.75];
        c.bounds[8] = [0.0, 0.0];
    }
    b
}

fn encode_any<const S: usize, const H: usize, const HR: usize>(
    b: &PolicyBundle<S, ACT, H, HR>,
) -> Vec<u8> {
    let mut buf = vec![0u8; PolicyBundle::<S, ACT, H, HR>::MAX_ENCODED_LEN];
    let n = b.encode(&mut buf).unwrap();
    buf.truncate(n);
    buf
}

/// The version-3 and version-4 headers, written independently of the loader.
mod v4 {
    use faultflow_core::FlowForm;
    use faultflow_core::bundle::{ContextInfo, Dims, SamplerParams};

    #[derive(serde::Serialize)]
    pub struct HeaderV3 {
        pub magic: [u8; 4],
        pub version: u16,
        pub dims: Dims,
        pub body_len: u32,
        pub sampler: SamplerParams,
        pub form: FlowForm,
    }

    #[derive(serde::Serialize)]
    pub struct HeaderV4 {
        pub magic: [u8; 4],
        pub version: u16,
        pub dims: Dims,
        pub body_len: u32,
        pub sampler: SamplerParams,
        pub form: FlowForm,
        pub context: Option<ContextInfo>,
    }
}

/// `blob` re-framed with a version-4 header whose context is `context` (CRC fixed).
fn as_v4<const S: usize, const H: usize, const HR: usize>(
    blob: &[u8],
    context: Option<faultflow_core::bundle::ContextInfo>,
) -> Vec<u8> {
    let (h, head_len) = PolicyBundle::<S, ACT, H, HR>::peek_header(blob).unwrap();
    let header = v4::HeaderV4 {
        magic: h.magic,
        version: 4,
        dims: h.dims,
        body_len: h.body_len,
        sampler: h.sampler,
        form: h.form,
        context,
    };
    let mut head = [0u8; 256];
    let mut out = postcard::to_slice(&header, &mut head).unwrap().to_vec();
    out.extend_from_slice(&blob[head_len..blob.len() - 4]);
    let crc = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI).checksum(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// A conditioned bundle round-trips in version 4 with its context; the header records the
/// layout and range; the encoding is deterministic and fits `MAX_ENCODED_LEN`.
#[test]
fn version_4_round_trip() {
    use faultflow_core::bundle::FORMAT_VERSION;
    let b = conditioned(21);
    let blob = encode_any(&*b);
    assert!(blob.len() <= Conditioned::MAX_ENCODED_LEN);
    let (h, head_len) = Conditioned::peek_header(&blob).unwrap();
    assert_eq!((h.version, Conditioned::VERSION), (FORMAT_VERSION, 4));
    assert_eq!(h.context, b.context);
    assert_eq!(h.dims.state, 22);
    let back = Conditioned::decode(&blob).unwrap();
    assert_eq!(back, *b);
    assert_eq!(blob, encode_any(&back));
    // The header is version 3's fields and then the context, as the format table says.
    let mut want = [0u8; 256];
    let want = postcard::to_slice(
        &v4::HeaderV4 {
            magic: h.magic,
            version: 4,
            dims: h.dims,
            body_len: h.body_len,
            sampler: h.sampler,
            form: h.form,
            context: b.context,
        },
        &mut want,
    )
    .unwrap();
    assert_eq!(&blob[..head_len], &want[..]);
    // In place, the meta carries the context.
    let (mut flow, mut retrieval) = (
        faultflow_core::nn::FlowNet::zeroed(),
        faultflow_core::nn::RetrievalNet::zeroed(),
    );
    let meta = Conditioned::decode_into(
        &blob,
        &mut flow,
        &mut retrieval,
        faultflow_core::bundle::Target::Both,
    )
    .unwrap();
    assert_eq!((meta.context, &flow), (b.context, &b.flow));
}

/// A blob conditioned on another context layout is refused with `ContextMismatch`, and so are
/// a conditioned blob given to an unconditioned loader and the other way round; each message
/// says which.
#[test]
fn context_layout_mismatches_are_typed() {
    use faultflow_core::context::LAYOUT;
    let b = conditioned(22);
    let blob = encode_any(&*b);
    // Another layout, every other check passing (valid CRC, dimensions, range).
    let mut other = b.context.unwrap();
    other.layout = LAYOUT + 1;
    let forged = as_v4::<22, 16, 0>(&blob, Some(other));
    let e = BundleError::ContextMismatch {
        expected: Some(LAYOUT),
        found: Some(LAYOUT + 1),
    };
    assert_eq!(Conditioned::decode(&forged), Err(e));
    let msg = e.to_string();
    assert!(
        msg.contains("layout 2") && msg.contains("layout 1"),
        "{msg}"
    );
    // A conditioned blob into the device's (unconditioned) type: the context is named before
    // the state width.
    let e = DeviceBundle::decode(&blob).unwrap_err();
    assert_eq!(
        e,
        BundleError::ContextMismatch {
            expected: None,
            found: Some(LAYOUT)
        }
    );
    assert!(e.to_string().contains("feeds none"), "{e}");
    // An unconditioned blob into the conditioned type, in version 3 and in version 4 with no
    // context.
    let plain = encode(&bundle(23));
    let plain_v4 = as_v4::<OBS, { faultflow_core::device::HIDDEN }, 0>(&plain, None);
    assert_eq!(
        DeviceBundle::decode(&plain_v4).unwrap(),
        DeviceBundle::decode(&plain).unwrap()
    );
    for blob in [&plain, &plain_v4] {
        let e = Conditioned::decode(blob).unwrap_err();
        assert_eq!(
            e,
            BundleError::ContextMismatch {
                expected: Some(LAYOUT),
                found: None
            }
        );
        assert!(e.to_string().contains("no fault context"), "{e}");
    }
    // A conditioned body under a version-4 header without its context.
    let stripped = as_v4::<22, 16, 0>(&blob, None);
    assert!(matches!(
        Conditioned::decode(&stripped),
        Err(BundleError::ContextMismatch { found: None, .. })
    ));
}

/// The encoder refuses what the decoder would: a context that does not match the state
/// width, and a range outside `BOUNDS` (which a forged blob also gets refused for).
#[test]
fn contexts_that_do_not_fit_are_refused_both_ways() {
    use faultflow_core::context::BOUNDS;
    let mut b = conditioned(24);
    let good = b.context;
    b.context = None;
    let mut buf = vec![0u8; Conditioned::MAX_ENCODED_LEN];
    assert!(matches!(
        b.encode(&mut buf),
        Err(BundleError::ContextMismatch { found: None, .. })
    ));
    let mut plain = bundle(25);
    plain.context = good;
    assert!(matches!(
        plain.encode(&mut vec![0u8; DeviceBundle::MAX_ENCODED_LEN + 200]),
        Err(BundleError::ContextMismatch { expected: None, .. })
    ));
    let blob = {
        b.context = good;
        encode_any(&*b)
    };
    for (i, bad) in [
        [BOUNDS[0][0] - 0.5, 0.0],
        [0.5, -0.5],
        [f32::NAN, 0.0],
        [0.0, f32::INFINITY],
    ]
    .into_iter()
    .enumerate()
    {
        let mut c = good.unwrap();
        c.bounds[i] = bad;
        b.context = Some(c);
        assert_eq!(b.encode(&mut buf), Err(BundleError::Malformed), "{bad:?}");
        let forged = as_v4::<22, 16, 0>(&blob, Some(c));
        assert_eq!(Conditioned::decode(&forged), Err(BundleError::Malformed));
    }
}

/// Unconditioned bundles are written exactly as before version 4: a version-3 header, byte
/// for byte the version-3 layout, and the same bytes read back as before.
#[test]
fn unconditioned_bundles_stay_version_3() {
    use faultflow_core::bundle::FORMAT_VERSION_UNCONDITIONED;
    let b = bundle(26);
    let blob = encode(&b);
    let (h, head_len) = DeviceBundle::peek_header(&blob).unwrap();
    assert_eq!((h.version, FORMAT_VERSION_UNCONDITIONED), (3, 3));
    assert_eq!(h.context, None);
    let mut want = [0u8; 128];
    let want = postcard::to_slice(
        &v4::HeaderV3 {
            magic: h.magic,
            version: 3,
            dims: h.dims,
            body_len: h.body_len,
            sampler: h.sampler,
            form: h.form,
        },
        &mut want,
    )
    .unwrap();
    assert_eq!(&blob[..head_len], &want[..]);
    assert_eq!(
        DeviceBundle::MAX_ENCODED_LEN,
        96 + DeviceBundle::BODY_LEN + 4
    );
    assert_eq!(*b, DeviceBundle::decode(&blob).unwrap());
}
