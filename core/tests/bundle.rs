//! The model blob: round trip, every typed error, and a fuzz-style run of random, truncated
//! and bit-flipped blobs through the loader (no panic, always a typed error).

use faultflow_core::SplitMix64;
use faultflow_core::bundle::{BundleError, ObsNorm, PolicyBundle, SamplerParams};
use faultflow_core::device::{BLOB_BUDGET, DeviceBundle};

fn bundle(seed: u64) -> Box<DeviceBundle> {
    let mut rng = SplitMix64::new(seed);
    let mut b = Box::new(DeviceBundle {
        sampler: SamplerParams::DEFAULT,
        form: faultflow_core::FlowForm::REFERENCE,
        flow: faultflow_core::nn::FlowNet::zeroed(),
        retrieval: faultflow_core::nn::RetrievalNet::zeroed(),
        obs_norm: ObsNorm::IDENTITY,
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
    let mut v3 = blob.clone();
    v3[4] = 3; // version varint right after the magic
    assert_eq!(
        DeviceBundle::decode(&v3),
        Err(BundleError::UnsupportedVersion { found: 3 })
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
    let mut other = PolicyBundle::<10, 2, 16> {
        sampler: SamplerParams::DEFAULT,
        form: faultflow_core::FlowForm::REFERENCE,
        flow: faultflow_core::nn::FlowNet::zeroed(),
        retrieval: faultflow_core::nn::RetrievalNet::zeroed(),
        obs_norm: ObsNorm::IDENTITY,
    };
    other.flow.init(&mut SplitMix64::new(3));
    let mut buf = vec![0u8; PolicyBundle::<10, 2, 16>::MAX_ENCODED_LEN];
    let n = other.encode(&mut buf).unwrap();
    match DeviceBundle::decode(&buf[..n]) {
        Err(BundleError::DimensionMismatch { expected, found }) => {
            assert_eq!(expected.hidden, 32);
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

/// A version-1 blob (no flow form in the header) still loads, as the reference form.
#[test]
fn version_1_blobs_load_as_the_reference_form() {
    use faultflow_core::FlowForm;
    use faultflow_core::bundle::{BundleHeader, Dims};
    #[derive(serde::Serialize)]
    struct HeaderV1 {
        magic: [u8; 4],
        version: u16,
        dims: Dims,
        body_len: u32,
        sampler: SamplerParams,
    }
    let mut b = bundle(8);
    b.form = FlowForm::REFERENCE;
    let v2 = encode(&b);
    let (h, head_len) = DeviceBundle::peek_header(&v2).unwrap();
    let BundleHeader {
        magic,
        dims,
        body_len,
        sampler,
        ..
    } = h;
    let mut head = [0u8; 96];
    let v1_head = postcard::to_slice(
        &HeaderV1 {
            magic,
            version: 1,
            dims,
            body_len,
            sampler,
        },
        &mut head,
    )
    .unwrap()
    .to_vec();
    let mut v1 = v1_head;
    v1.extend_from_slice(&v2[head_len..v2.len() - 4]);
    let crc = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI).checksum(&v1);
    v1.extend_from_slice(&crc.to_le_bytes());
    let back = DeviceBundle::decode(&v1).unwrap();
    assert_eq!(back, *b);
    assert_eq!(back.form, FlowForm::REFERENCE);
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
    let wide = ActionBox::<f32, 2>::uniform(-f32::MAX, f32::MAX);
    assert!(!wide.is_valid());
    assert!(ActionBox::<f32, 2>::uniform(-f32::MAX / 2.0, f32::MAX / 2.0).is_valid());
    let mut scratch = SamplerScratch::new();
    let r = select_action_in(
        &b.form,
        &b.flow,
        &mut scratch,
        &[0.0; 10],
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
