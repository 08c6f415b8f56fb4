//! Old blobs still load: the checked-in version-1 and version-2 blobs load through both
//! loaders (the host's `decode` and the firmware's in-place `load_into`) to the same
//! networks, and a blob of a version outside the supported range — older or newer — is
//! refused by both with `UnsupportedVersion`, whose message names the supported range.

mod fuzz_gen;

use faultflow_core::bundle::{FORMAT_VERSION, FORMAT_VERSION_MIN};
use faultflow_core::device::{DeviceFlowNet, DeviceRetrievalNet};
use faultflow_core::{BundleError, DeviceBundle, FlowForm};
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

#[test]
fn checked_in_blobs_load_through_both_loaders() {
    let (h1, _) = DeviceBundle::peek_header(BLOB_V1).unwrap();
    let (h2, _) = DeviceBundle::peek_header(BLOB_V2).unwrap();
    assert_eq!((h1.version, h2.version), (1, 2));
    let v1 = load_both(BLOB_V1);
    assert_eq!(v1.form, FlowForm::REFERENCE);
    let v2 = load_both(BLOB_V2);
    assert!(v2.form.log_flow && v2.form.residual);
    assert_ne!(v1.flow, v2.flow);
    // Both re-encode in this build's format to the same bundle.
    for b in [&v1, &v2] {
        let again = fuzz_gen::encode(b);
        assert_eq!(
            DeviceBundle::peek_header(&again).unwrap().0.version,
            FORMAT_VERSION
        );
        assert_eq!(*load_both(&again), **b);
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
    let range = format!("{FORMAT_VERSION_MIN} to {FORMAT_VERSION}");
    let mut flow = Box::new(DeviceFlowNet::zeroed());
    let mut retrieval = Box::new(DeviceRetrievalNet::zeroed());
    for version in [
        0,
        FORMAT_VERSION_MIN.wrapping_sub(1),
        FORMAT_VERSION + 1,
        FORMAT_VERSION + 2,
        200,
        u16::MAX,
    ] {
        for (blob, layout) in [(BLOB_V1, Layout::V1), (BLOB_V2, Layout::Current)] {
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
    // The versions in the range load, in the layout they were written in.
    for version in FORMAT_VERSION_MIN..=FORMAT_VERSION {
        let layout = fuzz_gen::layout_of(version);
        let blob = if layout == Layout::V1 {
            BLOB_V1
        } else {
            BLOB_V2
        };
        load_both(&with_version(blob, version, layout));
    }
}
