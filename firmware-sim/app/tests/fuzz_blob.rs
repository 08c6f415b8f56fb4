//! Fuzzes both blob loaders — the host's `DeviceBundle::decode` and the firmware's in-place
//! `blob::load_into` — with mutated and random inputs (generator: `fuzz_gen`).
//!
//! For every input: neither panics (each runs under `catch_unwind`; a panic is reported
//! with the case, its seed and the input's hex), both agree (both `Ok` with the same
//! contents, or the same `BundleError`; the firmware's own `Missing`/`TooLarge` only where
//! they apply), `peek_header` agrees with `decode`'s header stage, and an accepted blob is
//! valid (finite weights, a valid sampler and form, and it re-encodes to bytes that decode to
//! the same bundle). A freshly encoded bundle must load exactly when it is valid. The
//! outcome histogram is printed and must show the deep checks (behind the CRC) reached.
//!
//! `cargo test` runs [`CI_CASES`] cases; the full run (issue 13) is `tools/fuzz-blob.sh`,
//!
//! ```sh
//! FAULTFLOW_FUZZ_CASES=1000000 cargo test --release -p faultflow-firmware --test fuzz_blob -- --nocapture
//! ```
//!
//! (here, not in `faultflow-tests`, so a release build needs only the core and this crate).
//!
//! `FAULTFLOW_FUZZ_SEED` changes the seed; `FAULTFLOW_FUZZ_CASE=i` replays case `i` alone.

mod fuzz_gen;

use faultflow_core::bundle::{BundleHeader, FORMAT_VERSION, FORMAT_VERSION_MIN, SamplerParams};
use faultflow_core::device::{DeviceFlowNet, DeviceRetrievalNet};
use faultflow_core::{BundleError, DeviceBundle, FlowForm};
use faultflow_firmware::BlobError;
use faultflow_firmware::blob::{BLOB_MAX, Target, load_into};
use fuzz_gen::{Case, Class};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::panic::{AssertUnwindSafe, catch_unwind};

/// Cases of the seeded subset in `cargo test`.
const CI_CASES: u64 = 100_000;
/// The default seed.
const SEED: u64 = 0x0013_F022_B10B;

fn env_u64(name: &str) -> Option<u64> {
    let v = std::env::var(name).ok()?;
    let v = v.trim().replace('_', "");
    Some(match v.strip_prefix("0x") {
        Some(hex) => u64::from_str_radix(hex, 16).expect(name),
        None => v.parse().expect(name),
    })
}

/// The outcome of one input, as a histogram key.
fn variant(r: &Result<(), BundleError>) -> &'static str {
    match r {
        Ok(()) => "Ok",
        Err(BundleError::BadMagic) => "BadMagic",
        Err(BundleError::UnsupportedVersion { .. }) => "UnsupportedVersion",
        Err(BundleError::DimensionMismatch { .. }) => "DimensionMismatch",
        Err(BundleError::CrcMismatch { .. }) => "CrcMismatch",
        Err(BundleError::Truncated) => "Truncated",
        Err(BundleError::TrailingBytes { .. }) => "TrailingBytes",
        Err(BundleError::Malformed) => "Malformed",
        Err(BundleError::NonFinite) => "NonFinite",
        Err(BundleError::BufferTooSmall) => "BufferTooSmall",
    }
}

/// The variants past the CRC check.
const DEEP: [&str; 4] = ["Ok", "DimensionMismatch", "Malformed", "NonFinite"];

/// Whether sampler parameters are what the format promises (stated here independently of
/// the loaders): an action box of finite bounds and width, candidates, a finite reward shift.
fn sampler_valid(s: &SamplerParams) -> bool {
    s.action_low.is_finite()
        && s.action_high.is_finite()
        && s.action_low <= s.action_high
        // The sampler draws `low + (high − low)·u`: the width must be finite too.
        && (s.action_high - s.action_low).is_finite()
        && s.explore_candidates > 0
        && s.eval_candidates > 0
        && s.reward_shift.is_finite()
}

/// Whether a flow form is consistent: the log-flow extensions only with log flows,
/// finite non-negative betas, a finite positive flow scale.
fn form_valid(f: &FlowForm) -> bool {
    (f.log_flow || !(f.residual || f.observed_parent))
        && f.step_beta.is_finite()
        && f.step_beta >= 0.0
        && f.terminal_beta.is_finite()
        && f.terminal_beta >= 0.0
        && f.flow_scale.is_finite()
        && f.flow_scale > 0.0
}

/// Whether a decoded bundle is valid: the above and finite weights and normalisation.
fn valid(b: &DeviceBundle) -> bool {
    let mut finite = true;
    let mut b2 = b.clone();
    fuzz_gen::for_each_weight(&mut b2, |w| finite &= w.is_finite());
    finite && sampler_valid(&b.sampler) && form_valid(&b.form)
}

/// The histogram key of an outcome: the variant, for `Malformed` and `Truncated` with the
/// stage that refused (from the header as `peek_header` reads it).
fn outcome_key(
    r: &Result<(), BundleError>,
    peeked: &Result<(BundleHeader, usize), BundleError>,
) -> &'static str {
    match (r, peeked) {
        (Err(BundleError::Malformed), Err(_)) => "Malformed (header)",
        (Err(BundleError::Malformed), Ok((h, _))) => {
            if h.body_len as usize != DeviceBundle::BODY_LEN {
                "Malformed (body_len)"
            } else if !sampler_valid(&h.sampler) {
                "Malformed (sampler)"
            } else if !form_valid(&h.form) {
                "Malformed (form)"
            } else {
                "Malformed (body)"
            }
        }
        (Err(BundleError::Truncated), Err(_)) => "Truncated (header)",
        (Err(BundleError::Truncated), Ok(_)) => "Truncated (length)",
        _ => variant(r),
    }
}

/// Reusable buffers for the firmware loader.
struct Nets {
    flow: Box<DeviceFlowNet>,
    retrieval: Box<DeviceRetrievalNet>,
}

/// Checks one input; `Err` describes a violation.
fn check(case: &Case, index: u64, nets: &mut Nets) -> Result<&'static str, String> {
    let bytes = &case.bytes[..];
    let decoded = catch_unwind(|| DeviceBundle::decode(bytes))
        .map_err(|_| "DeviceBundle::decode panicked".to_string())?;
    let loaded = catch_unwind(AssertUnwindSafe(|| {
        load_into(bytes, &mut nets.flow, &mut nets.retrieval, Target::Both)
    }))
    .map_err(|_| "load_into panicked".to_string())?;
    let peeked = catch_unwind(|| DeviceBundle::peek_header(bytes))
        .map_err(|_| "peek_header panicked".to_string())?;

    // The two loaders agree.
    match (&decoded, &loaded) {
        (Ok(b), Ok(info)) => {
            if *nets.flow != b.flow || *nets.retrieval != b.retrieval {
                return Err("load_into wrote other weights than decode returned".into());
            }
            if info.sampler != b.sampler || info.form != b.form || info.obs_norm != b.obs_norm {
                return Err(format!("load_into info {info:?} differs from decode"));
            }
        }
        (Err(e), Err(BlobError::Bundle(f))) if e == f => {}
        (Err(BundleError::Truncated), Err(BlobError::Missing)) if bytes.is_empty() => {}
        (Err(_), Err(BlobError::TooLarge { len }))
            if bytes.len() > BLOB_MAX && *len as usize == bytes.len() => {}
        (d, l) => {
            return Err(format!(
                "loaders disagree: decode {:?}, load_into {l:?}",
                d.as_ref().map(|_| ())
            ));
        }
    }
    if bytes.is_empty() != matches!(loaded, Err(BlobError::Missing))
        || (bytes.len() > BLOB_MAX) != matches!(loaded, Err(BlobError::TooLarge { .. }))
    {
        return Err(format!("load_into's own errors misapplied: {loaded:?}"));
    }

    // `peek_header` is `decode`'s first stage: its error is decode's, and past it decode
    // cannot fail on magic or version.
    match &peeked {
        Err(e) if decoded.as_ref().err() != Some(e) => {
            return Err(format!(
                "peek_header {e:?} but decode {:?}",
                decoded.as_ref().err()
            ));
        }
        Ok(_)
            if matches!(
                decoded,
                Err(BundleError::BadMagic | BundleError::UnsupportedVersion { .. })
            ) =>
        {
            return Err(format!(
                "peek_header accepted, decode {:?}",
                decoded.as_ref().err()
            ));
        }
        Ok((h, _)) if !(FORMAT_VERSION_MIN..=FORMAT_VERSION).contains(&h.version) => {
            return Err(format!("peek_header accepted version {}", h.version));
        }
        _ => {}
    }

    if matches!(decoded, Err(BundleError::BufferTooSmall)) {
        return Err("decode returned an encoding error".into());
    }

    // An accepted blob is valid and round-trips.
    if let Ok(b) = &decoded {
        if !valid(b) {
            return Err(format!(
                "accepted an invalid bundle: {:?} {:?}",
                b.sampler, b.form
            ));
        }
        let again = fuzz_gen::encode(b);
        match DeviceBundle::decode(&again) {
            Ok(b2) if b2 == *b => {}
            r => {
                return Err(format!(
                    "re-encoding does not decode to the same: {:?}",
                    r.err()
                ));
            }
        }
    }

    // A fresh bundle loads exactly when it is valid, with the typed reason otherwise.
    if let Some(b) = &case.fresh {
        let header_ok = {
            let mut z = b.clone();
            fuzz_gen::for_each_weight(&mut z, |w| *w = 0.0);
            valid(&z)
        };
        let expected = if !header_ok {
            Err(BundleError::Malformed)
        } else if !valid(b) {
            Err(BundleError::NonFinite)
        } else {
            Ok(())
        };
        let got = decoded.as_ref().map(|_| ()).map_err(|e| *e);
        if got != expected || decoded.as_ref().is_ok_and(|d| d != &**b) {
            return Err(format!("fresh bundle: expected {expected:?}, got {got:?}"));
        }
    }

    // Restoring the factory retrieval network: same checks, except that the flow network's
    // weights are skipped (checked at boot).
    if index.is_multiple_of(8) {
        let mut flow = DeviceFlowNet::zeroed();
        let r = catch_unwind(AssertUnwindSafe(|| {
            load_into(bytes, &mut flow, &mut nets.retrieval, Target::RetrievalOnly)
        }))
        .map_err(|_| "load_into (retrieval only) panicked".to_string())?;
        let ok = match (&decoded, &r) {
            (Ok(b), Ok(_)) => *nets.retrieval == b.retrieval && flow == DeviceFlowNet::zeroed(),
            (
                Err(BundleError::NonFinite),
                Ok(_) | Err(BlobError::Bundle(BundleError::NonFinite)),
            ) => true,
            (Err(_), Err(_)) => r == loaded,
            _ => false,
        };
        if !ok {
            return Err(format!(
                "retrieval-only load {r:?} vs decode {:?}",
                decoded.as_ref().err()
            ));
        }
    }

    Ok(outcome_key(&decoded.map(|_| ()), &peeked))
}

fn hex(bytes: &[u8]) -> String {
    let mut s = String::with_capacity(2 * bytes.len());
    for b in bytes {
        let _ = write!(s, "{b:02x}");
    }
    s
}

/// Runs `cases` cases of `seed` (from `first`), panicking with a report on any violation.
fn run(seed: u64, first: u64, cases: u64) -> BTreeMap<(Class, &'static str), u64> {
    let pool = fuzz_gen::seed_pool(seed);
    let mut nets = Nets {
        flow: Box::new(DeviceFlowNet::zeroed()),
        retrieval: Box::new(DeviceRetrievalNet::zeroed()),
    };
    let mut hist = BTreeMap::new();
    for index in first..first + cases {
        let case = fuzz_gen::case(seed, index, &pool);
        match check(&case, index, &mut nets) {
            Ok(key) => {
                *hist.entry((case.class, key)).or_insert(0) += 1;
                // The firmware's own refusals (decode says Truncated or something else).
                let own = if case.bytes.is_empty() {
                    Some("load_into Missing")
                } else if case.bytes.len() > BLOB_MAX {
                    Some("load_into TooLarge")
                } else {
                    None
                };
                if let Some(own) = own {
                    *hist.entry((case.class, own)).or_insert(0) += 1;
                }
            }
            Err(why) => {
                let path = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
                    .join(format!("fuzz_blob-{seed:#x}-{index}.bin"));
                let _ = std::fs::write(&path, &case.bytes);
                panic!(
                    "fuzz case {index} (seed {seed:#x}, replay with FAULTFLOW_FUZZ_SEED={seed:#x} \
                     FAULTFLOW_FUZZ_CASE={index}): {why}\nclass {:?}, ops {:?}, {} bytes \
                     (written to {})\nhex: {}",
                    case.class,
                    case.ops,
                    case.bytes.len(),
                    path.display(),
                    hex(&case.bytes)
                );
            }
        }
    }
    hist
}

fn print_histogram(hist: &BTreeMap<(Class, &'static str), u64>) {
    let mut variants: Vec<&str> = hist.keys().map(|(_, v)| *v).collect();
    variants.sort();
    variants.dedup();
    let mut out = format!("{:<22}", "outcome");
    for c in Class::ALL {
        let _ = write!(out, "{:>12}", format!("{c:?}"));
    }
    let _ = writeln!(out, "{:>12}", "total");
    for v in variants {
        let _ = write!(out, "{v:<22}");
        let mut total = 0;
        for c in Class::ALL {
            let n = hist.get(&(c, v)).copied().unwrap_or(0);
            total += n;
            let _ = write!(out, "{n:>12}");
        }
        let _ = writeln!(out, "{total:>12}");
    }
    println!("{out}");
}

#[test]
fn fuzz_blob_loaders() {
    let seed = env_u64("FAULTFLOW_FUZZ_SEED").unwrap_or(SEED);
    if let Some(index) = env_u64("FAULTFLOW_FUZZ_CASE") {
        let pool = fuzz_gen::seed_pool(seed);
        let case = fuzz_gen::case(seed, index, &pool);
        println!(
            "case {index}: class {:?}, ops {:?}, {} bytes\nhex: {}",
            case.class,
            case.ops,
            case.bytes.len(),
            hex(&case.bytes)
        );
        run(seed, index, 1);
        return;
    }
    let cases = env_u64("FAULTFLOW_FUZZ_CASES").unwrap_or(CI_CASES);
    let t = std::time::Instant::now();
    let hist = run(seed, 0, cases);
    let secs = t.elapsed().as_secs_f64();
    println!("{cases} cases of seed {seed:#x} in {secs:.1} s, no panic, loaders agree:");
    print_histogram(&hist);

    // The fuzzer must not degenerate into CRC failures: the CRC-fixed classes reach the
    // checks behind the CRC, and every reachable outcome is reached.
    let count = |pred: &dyn Fn(Class, &str) -> bool| -> u64 {
        hist.iter()
            .filter(|((c, v), _)| pred(*c, v))
            .map(|(_, n)| *n)
            .sum()
    };
    let fixed = count(&|c, _| c == Class::Fixed);
    let fixed_deep = count(&|c, v| c == Class::Fixed && DEEP.iter().any(|d| v.starts_with(d)));
    assert!(
        fixed_deep * 2 > fixed,
        "only {fixed_deep} of {fixed} CRC-fixed mutations got past the CRC"
    );
    let min = (cases / 2000).max(1);
    for own in ["load_into Missing", "load_into TooLarge"] {
        assert!(count(&|_, w| w == own) > 0, "{own} never reached");
    }
    for v in [
        "Ok",
        "BadMagic",
        "UnsupportedVersion",
        "DimensionMismatch",
        "CrcMismatch",
        "Truncated (header)",
        "Truncated (length)",
        "TrailingBytes",
        "Malformed (header)",
        "Malformed (body_len)",
        "Malformed (sampler)",
        "Malformed (form)",
        "NonFinite",
    ] {
        let n = count(&|_, w| w == v);
        assert!(n >= min, "{v} reached {n} times (< {min})");
        if DEEP.iter().any(|d| v.starts_with(d)) {
            let n = count(&|c, w| w == v && c != Class::Fresh);
            assert!(n >= min, "{v} reached by mutations only {n} times");
        }
    }
}

/// Found by this fuzzer (seed 0x13f022b10b, case 213): a CRC-valid blob whose action box is
/// `[−f32::MAX, f32::MAX]` — finite bounds, but a width that overflows — was accepted by both
/// loaders; the firmware booted and then failed every action selection (the draw
/// `lo + (hi − lo)·u` is infinite). Both loaders now refuse it as malformed, and the firmware
/// boots into safe mode instead.
#[test]
fn an_action_box_of_infinite_width_is_refused() {
    use faultflow_core::FaultSpec;
    use faultflow_firmware::{
        Event, Firmware, FirmwareConfig, Mode, SafeReason, SimBoard, SimSetup,
    };
    let (mut h, head_len) = DeviceBundle::peek_header(fuzz_gen::BLOB_V2).unwrap();
    // The header of case 213 (its sampler and form).
    h.sampler.action_low = -f32::MAX;
    h.sampler.action_high = f32::MAX;
    h.sampler.explore_candidates = 79;
    h.sampler.eval_candidates = 509;
    h.sampler.flow_actions = 16;
    h.sampler.reward_shift = -1.1530167;
    h.form = faultflow_core::FlowForm {
        terminal_beta: 1e-45,
        ..faultflow_core::FlowForm::REFERENCE
    };
    let body = &fuzz_gen::BLOB_V2[head_len..fuzz_gen::BLOB_V2.len() - 4];
    let bad = fuzz_gen::assemble(
        &fuzz_gen::encode_header(&h, fuzz_gen::Layout::Current),
        body,
    );
    assert_eq!(DeviceBundle::decode(&bad), Err(BundleError::Malformed));
    let mut nets = Nets {
        flow: Box::new(DeviceFlowNet::zeroed()),
        retrieval: Box::new(DeviceRetrievalNet::zeroed()),
    };
    assert_eq!(
        load_into(&bad, &mut nets.flow, &mut nets.retrieval, Target::Both),
        Err(BlobError::Bundle(BundleError::Malformed))
    );
    // Half that width is fine.
    h.sampler.action_low = -f32::MAX / 2.0;
    h.sampler.action_high = f32::MAX / 2.0;
    let ok = fuzz_gen::assemble(
        &fuzz_gen::encode_header(&h, fuzz_gen::Layout::Current),
        body,
    );
    assert!(DeviceBundle::decode(&ok).is_ok());
    assert!(load_into(&ok, &mut nets.flow, &mut nets.retrieval, Target::Both).is_ok());

    let setup = SimSetup {
        seed: 3,
        fault: FaultSpec::parse("actuator").unwrap(),
        fault_at_episode: None,
        nan_at_tick: None,
    };
    let mut board = SimBoard::new(setup, &bad, |_: &Event| {}).unwrap();
    let mut fw = Box::new(Firmware::new(FirmwareConfig::DEFAULT));
    let why = fw.boot(&mut board).expect_err("booted");
    assert_eq!(
        why,
        SafeReason::Blob(BlobError::Bundle(BundleError::Malformed))
    );
    assert_eq!(fw.mode(), Mode::Safe(why));
}
