//! Old blobs and old headers: the checked-in blobs (version 1, version 2 and any checked in
//! later) load through both loaders (the host's `decode` and the firmware's in-place
//! `load_into`) to the same networks when their dimensions are the device's, and are refused
//! by both with the same `DimensionMismatch` naming their dimensions when not; a device-type
//! body re-framed with a version-1 or version-2 header (no retrieval width: read as `HR = H`)
//! loads exactly when the device's `HR` is `H`; and a blob of a version outside the
//! supported range — older or newer — is refused by both with `UnsupportedVersion`, whose
//! message names the supported range. Nothing here assumes the device's dimensions.

mod fuzz_gen;

use faultflow_core::bundle::{
    Dims, FORMAT_VERSION, FORMAT_VERSION_MIN, FORMAT_VERSION_UNCONDITIONED, SamplerParams,
};
use faultflow_core::device::{
    ACTION, DeviceFlowNet, DeviceRetrievalNet, HIDDEN, RETRIEVAL_HIDDEN, STATE,
};
use faultflow_core::{BundleError, DeviceBundle, FlowForm, SplitMix64};
use faultflow_firmware::BlobError;
use faultflow_firmware::blob::{Target, load_into};
use fuzz_gen::{BLOB_V1, BLOB_V2, Layout};

/// Loads `bytes` with both loaders, checks they agree, returns the bundle.
fn load_both(bytes: &[u8]) -> Box<DeviceBundle> {
    let b = Box::new(DeviceBundle::decode(bytes).expect("decode"));
    let mut flow = Box::new(DeviceFlowNet::zeroed());
    let mut retrieval = Box::new(DeviceRetrievalNet::zeroed());
    let info = load_into(bytes, &mut flow, &mut retrieval, Target::Both).expect("load_into");
    assert_eq!(*flow, b.flow);
    assert_eq!(*retrieval, b.retrieval);
    assert_eq!(info.sampler, b.sampler);
    assert_eq!(info.form, b.form);
    assert_eq!(info.obs_norm, b.obs_norm);
    let mut retrieval2 = Box::new(DeviceRetrievalNet::zeroed());
    load_into(bytes, &mut flow, &mut retrieval2, Target::RetrievalOnly).expect("restore");
    assert_eq!(*retrieval2, b.retrieval);
    b
}

/// Both loaders (both targets) refuse `bytes` with `e`.
fn refused_by_both(bytes: &[u8], e: BundleError) {
    assert_eq!(DeviceBundle::decode(bytes).err(), Some(e));
    let mut flow = Box::new(DeviceFlowNet::zeroed());
    let mut retrieval = Box::new(DeviceRetrievalNet::zeroed());
    for target in [Target::Both, Target::RetrievalOnly] {
        assert_eq!(
            load_into(bytes, &mut flow, &mut retrieval, target).err(),
            Some(BlobError::Bundle(e)),
            "{target:?}"
        );
    }
}

/// Both loaders refuse `bytes`, whose header says `found`, as a dimension mismatch, and the
/// message names both dimensions.
fn mismatch_by_both(bytes: &[u8], found: Dims) {
    assert_ne!(found, DeviceBundle::DIMS);
    let e = BundleError::DimensionMismatch {
        expected: DeviceBundle::DIMS,
        found,
    };
    refused_by_both(bytes, e);
    let name = |d: Dims| {
        format!(
            "S={} A={} H={} HR={}",
            d.state, d.action, d.hidden, d.retrieval_hidden
        )
    };
    for msg in [e.to_string(), BlobError::Bundle(e).to_string()] {
        assert!(
            msg.contains(&format!("is for {}", name(found))),
            "{msg} does not name the blob's dimensions"
        );
        assert!(
            msg.contains(&format!("expected {}", name(DeviceBundle::DIMS))),
            "{msg}"
        );
    }
}

#[test]
fn checked_in_blobs_load_through_both_loaders_or_are_refused_by_dimensions() {
    let (h1, n1) = DeviceBundle::peek_header(BLOB_V1).unwrap();
    let (h2, n2) = DeviceBundle::peek_header(BLOB_V2).unwrap();
    assert_eq!((h1.version, h2.version), (1, 2));
    // Old headers read as HR = H.
    assert_eq!(h1.dims.retrieval_hidden, h1.dims.hidden);
    assert_eq!(h2.dims.retrieval_hidden, h2.dims.hidden);
    // The harness writes the old layouts byte for byte as they were written.
    assert_eq!(fuzz_gen::encode_header(&h1, Layout::V1), BLOB_V1[..n1]);
    assert_eq!(fuzz_gen::encode_header(&h2, Layout::V2), BLOB_V2[..n2]);

    let mut loaded = Vec::new();
    for (name, blob) in fuzz_gen::checked_in_blobs() {
        let (h, n) = DeviceBundle::peek_header(&blob).unwrap();
        assert!(
            (FORMAT_VERSION_MIN..=FORMAT_VERSION).contains(&h.version),
            "{name}"
        );
        assert_eq!(
            fuzz_gen::encode_header(&h, fuzz_gen::layout_of(h.version)),
            blob[..n],
            "{name}: the harness's layout of version {}",
            h.version
        );
        if h.dims != DeviceBundle::DIMS {
            println!(
                "{name}: version {}, {:?}: a dimension mismatch",
                h.version, h.dims
            );
            mismatch_by_both(&blob, h.dims);
            continue;
        }
        println!("{name}: version {}, {:?}: loads", h.version, h.dims);
        let b = load_both(&blob);
        match h.version {
            1 => assert_eq!(b.form, FlowForm::REFERENCE, "{name}"),
            _ => assert_eq!(b.form, h.form, "{name}"),
        }
        // It re-encodes in this build's format to the same bundle: an unconditioned one is
        // written as version 3, whatever the newest version.
        let again = fuzz_gen::encode(&b);
        assert_eq!(
            DeviceBundle::peek_header(&again).unwrap().0.version,
            DeviceBundle::VERSION
        );
        assert_eq!(DeviceBundle::VERSION, FORMAT_VERSION_UNCONDITIONED);
        assert_eq!(*load_both(&again), *b);
        loaded.push(b);
    }
    // The two H = 32 blobs are different models.
    if DeviceBundle::DIMS == h1.dims {
        assert_eq!(loaded.len(), 2, "both H = 32 blobs load");
        assert_ne!(loaded[0].flow, loaded[1].flow);
        assert!(loaded[1].form.log_flow && loaded[1].form.residual);
    }
}

/// A device-type bundle (`form` must suit the device's retrieval width).
fn device_blob(seed: u64, form: FlowForm) -> (Box<DeviceBundle>, Vec<u8>) {
    let mut b = fuzz_gen::random_bundle::<STATE, ACTION, HIDDEN, RETRIEVAL_HIDDEN>(
        &mut SplitMix64::new(seed),
        false,
    );
    b.sampler = SamplerParams::DEFAULT;
    b.form = form;
    let blob = fuzz_gen::encode(&b);
    (b, blob)
}

#[test]
fn old_headers_of_the_device_type_load_only_when_hr_is_h() {
    // Version 1 has no form (read as the reference), version 2 no retrieval width (read as
    // HR = H, whatever the body holds).
    let (b, blob) = device_blob(1, FlowForm::LOG_RESIDUAL);
    assert_eq!(*load_both(&blob), *b);
    let old_dims = Dims {
        retrieval_hidden: HIDDEN as u32,
        ..DeviceBundle::DIMS
    };
    for layout in [Layout::V1, Layout::V2] {
        let old = fuzz_gen::reframe(&blob, layout);
        let (h, _) = DeviceBundle::peek_header(&old).unwrap();
        assert_eq!(h.dims, old_dims, "{layout:?}");
        if RETRIEVAL_HIDDEN == HIDDEN {
            let got = load_both(&old);
            let want = if layout == Layout::V1 {
                FlowForm::REFERENCE
            } else {
                b.form
            };
            assert_eq!(got.form, want);
            assert_eq!((&got.flow, &got.retrieval), (&b.flow, &b.retrieval));
            assert_eq!((got.sampler, got.obs_norm), (b.sampler, b.obs_norm));
        } else {
            // The body is a device type's, the header says HR = H: refused before the body.
            mismatch_by_both(&old, old_dims);
        }
    }
    // A reference-form device bundle (encodable only with a retrieval network).
    if RETRIEVAL_HIDDEN != 0 {
        let (b, blob) = device_blob(2, FlowForm::REFERENCE);
        let old = fuzz_gen::as_v1(&blob);
        if RETRIEVAL_HIDDEN == HIDDEN {
            assert_eq!(*load_both(&old), *b);
        } else {
            mismatch_by_both(&old, old_dims);
        }
    }
}

#[test]
fn no_retrieval_network_needs_an_observed_parent_form() {
    // Whatever the device: the loaders' verdict on a version-3 header that claims the
    // device's dimensions with a retrieved-parent form.
    let (_, blob) = device_blob(3, FlowForm::LOG_RESIDUAL);
    let (mut h, n) = DeviceBundle::peek_header(&blob).unwrap();
    h.form.observed_parent = false;
    let forged = fuzz_gen::assemble(
        &fuzz_gen::encode_header(&h, Layout::V3),
        &blob[n..blob.len() - 4],
    );
    if RETRIEVAL_HIDDEN == 0 {
        refused_by_both(&forged, BundleError::NeedsRetrieval);
    } else {
        load_both(&forged);
    }
}

/// `blob` with its header's version set to `version` (in `layout`), length and CRC valid.
fn with_version(blob: &[u8], version: u16, layout: Layout) -> Vec<u8> {
    let (mut h, head_len) = DeviceBundle::peek_header(blob).unwrap();
    h.version = version;
    let out = fuzz_gen::assemble(
        &fuzz_gen::encode_header(&h, layout),
        &blob[head_len..blob.len() - 4],
    );
    assert_eq!(
        u32::from_le_bytes(out[out.len() - 4..].try_into().unwrap()),
        fuzz_gen::crc(&out[..out.len() - 4]),
    );
    out
}

#[test]
fn versions_outside_the_range_are_refused_by_name() {
    let range = format!("reads {FORMAT_VERSION_MIN} to {FORMAT_VERSION}");
    let mut flow = Box::new(DeviceFlowNet::zeroed());
    let mut retrieval = Box::new(DeviceRetrievalNet::zeroed());
    let (_, fresh) = device_blob(4, FlowForm::LOG_RESIDUAL);
    let mut blobs: Vec<Vec<u8>> = fuzz_gen::checked_in_blobs()
        .into_iter()
        .map(|(_, b)| b)
        .collect();
    blobs.push(fresh.clone());
    for version in [
        0,
        FORMAT_VERSION_MIN.wrapping_sub(1),
        FORMAT_VERSION + 1,
        FORMAT_VERSION + 2,
        200,
        u16::MAX,
    ] {
        for blob in &blobs {
            for layout in Layout::ALL {
                let bad = with_version(blob, version, layout);
                let e = BundleError::UnsupportedVersion { found: version };
                assert_eq!(DeviceBundle::decode(&bad), Err(e), "version {version}");
                assert_eq!(DeviceBundle::peek_header(&bad), Err(e));
                let fw = load_into(&bad, &mut flow, &mut retrieval, Target::Both);
                assert_eq!(fw, Err(BlobError::Bundle(e)));
                for msg in [e.to_string(), BlobError::Bundle(e).to_string()] {
                    assert!(msg.contains(&format!("version {version} ")), "{msg}");
                    assert!(msg.contains(&range), "{msg} does not name {range}");
                }
            }
        }
    }
    // The versions in the range are read, in the layout they were written in: a device-type
    // body loads (with an old header only if HR = H, else a dimension mismatch).
    for version in FORMAT_VERSION_MIN..=FORMAT_VERSION {
        let layout = fuzz_gen::layout_of(version);
        let blob = with_version(&fresh, version, layout);
        let (h, _) = DeviceBundle::peek_header(&blob).unwrap();
        assert_eq!(h.version, version);
        if h.dims == DeviceBundle::DIMS {
            load_both(&blob);
        } else {
            assert!(version < 3 && RETRIEVAL_HIDDEN != HIDDEN);
            mismatch_by_both(&blob, h.dims);
        }
    }
}
