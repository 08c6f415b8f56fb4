//! Fuzzes both blob loaders — the host's `DeviceBundle::decode` and the firmware's in-place
//! `blob::load_into` — with mutated and random inputs (generator: `fuzz_gen`).
//!
//! For every input: neither panics (each runs under `catch_unwind`; a panic is reported
//! with the case, its seed and the input's hex), both agree (both `Ok` with the same
//! contents, or the same `BundleError`; the firmware's own `Missing`/`TooLarge` only where
//! they apply), `peek_header` agrees with `decode`'s header stage, and an accepted blob is
//! valid (finite weights, a valid sampler and form, and it re-encodes to bytes that decode to
//! the same bundle; `HR = 0` only with an observed-parent form). A freshly encoded bundle
//! must be encoded exactly when its form suits its `HR`, and load exactly when it is valid.
//! The outcome histogram is printed and must show the deep checks (behind the CRC) reached.
//!
//! The harness is generic over the bundle type and assumes no dimensions: it runs the device
//! type (`DeviceBundle`, both loaders) and, on a quarter as many cases, `decode` alone for a
//! twin with the device's `S, A, H` and the other kind of retrieval network (`HR = 0` if the
//! device has one, `HR = H` if not), so `NeedsRetrieval` is reached whatever the device is.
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

use faultflow_core::bundle::{
    BundleHeader, ContextInfo, FORMAT_VERSION, FORMAT_VERSION_MIN, SamplerParams,
};
use faultflow_core::context::{BOUNDS, CONDITIONED_STATE, LAYOUT};
use faultflow_core::device::{
    ACTION, DeviceFlowNet, DeviceRetrievalNet, HIDDEN, RETRIEVAL_HIDDEN, STATE,
};
use faultflow_core::{BundleError, DeviceBundle, FlowForm, PolicyBundle};
use faultflow_firmware::BlobError;
use faultflow_firmware::blob::{BLOB_MAX, Target, load_into};
use fuzz_gen::{Case, Class, Layout};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::panic::{AssertUnwindSafe, catch_unwind};

/// Cases of the seeded subset in `cargo test`.
const CI_CASES: u64 = 100_000;
/// The default seed.
const SEED: u64 = 0x0013_F022_B10B;
/// The twin's share of the cases (1 in this many).
const TWIN_SHARE: u64 = 4;

/// The retrieval width of the twin: none if the device has a retrieval network, `H` if not.
const TWIN_HR: usize = if RETRIEVAL_HIDDEN == 0 { HIDDEN } else { 0 };
/// The device's networks with the other kind of retrieval network. Only `decode` reads it
/// (the firmware loader is the device's), so that `NeedsRetrieval` (a type without a
/// retrieval network) and the old headers' `HR = H` are fuzzed whatever the device is.
type Twin = PolicyBundle<STATE, ACTION, HIDDEN, TWIN_HR>;
/// The device's bundle type, spelled out for the generic harness.
type DeviceCase = Case<STATE, ACTION, HIDDEN, RETRIEVAL_HIDDEN>;
type Hist = BTreeMap<(Class, &'static str), u64>;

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
        Err(BundleError::NeedsRetrieval) => "NeedsRetrieval",
        Err(BundleError::ContextMismatch { .. }) => "ContextMismatch",
        Err(BundleError::BufferTooSmall) => "BufferTooSmall",
    }
}

/// The variants past the CRC check.
const DEEP: [&str; 6] = [
    "Ok",
    "ContextMismatch",
    "DimensionMismatch",
    "Malformed",
    "NeedsRetrieval",
    "NonFinite",
];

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

/// Whether a form can run on networks of retrieval width `hr`: without a retrieval network
/// (`hr = 0`) only an observed-parent form.
fn retrieval_ok(hr: usize, f: &FlowForm) -> bool {
    hr != 0 || f.observed_parent
}

/// Whether a context range is what the format promises: finite, ordered, inside `BOUNDS`.
fn context_valid(c: &ContextInfo) -> bool {
    c.bounds
        .iter()
        .zip(&BOUNDS)
        .all(|(&[lo, hi], &[blo, bhi])| blo <= lo && lo <= hi && hi <= bhi)
}

/// Whether a decoded bundle is valid: the above, finite weights and normalisation, and the
/// context of its type (this build's layout when `S` is the conditioned width, else none).
fn valid<const S: usize, const A: usize, const H: usize, const HR: usize>(
    b: &PolicyBundle<S, A, H, HR>,
) -> bool {
    let mut finite = true;
    let mut b2 = b.clone();
    fuzz_gen::for_each_weight(&mut b2, |w| finite &= w.is_finite());
    let want = (S == CONDITIONED_STATE).then_some(LAYOUT);
    finite
        && sampler_valid(&b.sampler)
        && form_valid(&b.form)
        && retrieval_ok(HR, &b.form)
        && b.context.map(|c| c.layout) == want
        && b.context.as_ref().is_none_or(context_valid)
}

/// The histogram key of an outcome: the variant, for `Malformed` and `Truncated` with the
/// stage that refused (from the header as `peek_header` reads it; `body_len`: the type's).
fn outcome_key(
    r: &Result<(), BundleError>,
    peeked: &Result<(BundleHeader, usize), BundleError>,
    body_len: usize,
) -> &'static str {
    match (r, peeked) {
        (Err(BundleError::Malformed), Err(_)) => "Malformed (header)",
        (Err(BundleError::Malformed), Ok((h, _))) => {
            if h.body_len as usize != body_len {
                "Malformed (body_len)"
            } else if !sampler_valid(&h.sampler) {
                "Malformed (sampler)"
            } else if !form_valid(&h.form) {
                "Malformed (form)"
            } else if h.context.as_ref().is_some_and(|c| !context_valid(c)) {
                "Malformed (context)"
            } else {
                "Malformed (body)"
            }
        }
        (Err(BundleError::Truncated), Err(_)) => "Truncated (header)",
        (Err(BundleError::Truncated), Ok(_)) => "Truncated (length)",
        _ => variant(r),
    }
}

type Decoded<const S: usize, const A: usize, const H: usize, const HR: usize> = (
    Result<PolicyBundle<S, A, H, HR>, BundleError>,
    Result<(BundleHeader, usize), BundleError>,
);

/// The checks of `decode` and `peek_header` alone, for any bundle type; returns both results.
fn check_decode<const S: usize, const A: usize, const H: usize, const HR: usize>(
    case: &Case<S, A, H, HR>,
) -> Result<Decoded<S, A, H, HR>, String> {
    let bytes = &case.bytes[..];
    let decoded = catch_unwind(|| PolicyBundle::<S, A, H, HR>::decode(bytes))
        .map_err(|_| "decode panicked".to_string())?;
    let peeked = catch_unwind(|| PolicyBundle::<S, A, H, HR>::peek_header(bytes))
        .map_err(|_| "peek_header panicked".to_string())?;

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
        // Before version 4 the header has no context.
        Ok((h, _)) if h.version < 4 && h.context.is_some() => {
            return Err(format!(
                "a version-{} header read with a context",
                h.version
            ));
        }
        // Before version 3 the header has no retrieval width: it reads as `HR = H`.
        Ok((h, _)) if h.version < 3 && h.dims.retrieval_hidden != h.dims.hidden => {
            return Err(format!(
                "a version-{} header read as {:?} (HR must be H)",
                h.version, h.dims
            ));
        }
        _ => {}
    }
    if let (Err(BundleError::NeedsRetrieval), Ok((h, _))) = (&decoded, &peeked)
        && (HR != 0 || h.form.observed_parent)
    {
        return Err(format!("NeedsRetrieval for HR = {HR}, form {:?}", h.form));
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
        match PolicyBundle::<S, A, H, HR>::decode(&again) {
            Ok(b2) if b2 == *b => {}
            r => {
                return Err(format!(
                    "re-encoding does not decode to the same: {:?}",
                    r.err()
                ));
            }
        }
    }

    // A fresh bundle is encoded exactly when its form suits its retrieval width, and loads
    // exactly when it is valid, with the typed reason otherwise.
    if let Some((b, verdict)) = &case.fresh {
        let want = if retrieval_ok(HR, &b.form) {
            Ok(())
        } else {
            Err(BundleError::NeedsRetrieval)
        };
        if *verdict != want {
            return Err(format!("encode: expected {want:?}, got {verdict:?}"));
        }
        if verdict.is_ok() {
            // The harness writes version 3 as the encoder does.
            let (h, n) = peeked.as_ref().map_err(|e| format!("fresh header {e:?}"))?;
            if fuzz_gen::encode_header(h, Layout::V3) != bytes[..*n] {
                return Err("the harness's version-3 header differs from encode's".into());
            }
        }
        let mut finite = true;
        let mut z = b.clone();
        fuzz_gen::for_each_weight(&mut z, |w| finite &= w.is_finite());
        let expected = if !(sampler_valid(&b.sampler) && form_valid(&b.form)) {
            Err(BundleError::Malformed)
        } else if !retrieval_ok(HR, &b.form) {
            Err(BundleError::NeedsRetrieval)
        } else if !finite {
            Err(BundleError::NonFinite)
        } else {
            Ok(())
        };
        let got = decoded.as_ref().map(|_| ()).map_err(|e| *e);
        if got != expected || decoded.as_ref().is_ok_and(|d| d != &**b) {
            return Err(format!("fresh bundle: expected {expected:?}, got {got:?}"));
        }
    }
    Ok((decoded, peeked))
}

/// Reusable buffers for the firmware loader.
struct Nets {
    flow: Box<DeviceFlowNet>,
    retrieval: Box<DeviceRetrievalNet>,
}

/// Checks one input of the device type with both loaders; `Err` describes a violation.
fn check(case: &DeviceCase, index: u64, nets: &mut Nets) -> Result<&'static str, String> {
    let bytes = &case.bytes[..];
    let (decoded, peeked) = check_decode(case)?;
    let loaded = catch_unwind(AssertUnwindSafe(|| {
        load_into(bytes, &mut nets.flow, &mut nets.retrieval, Target::Both)
    }))
    .map_err(|_| "load_into panicked".to_string())?;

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

    Ok(outcome_key(
        &decoded.map(|_| ()),
        &peeked,
        DeviceBundle::BODY_LEN,
    ))
}

/// Checks one input of the twin type (`decode` only).
fn check_twin(case: &Case<STATE, ACTION, HIDDEN, TWIN_HR>) -> Result<&'static str, String> {
    let (decoded, peeked) = check_decode(case)?;
    Ok(outcome_key(&decoded.map(|_| ()), &peeked, Twin::BODY_LEN))
}

fn hex(bytes: &[u8]) -> String {
    let mut s = String::with_capacity(2 * bytes.len());
    for b in bytes {
        let _ = write!(s, "{b:02x}");
    }
    s
}

/// Runs `cases` cases of `seed` (from `first`) for bundle type `PolicyBundle<S, A, H, HR>`
/// (`what` names it in reports) through `check`, panicking with a report on any violation.
/// With `firmware`, the firmware loader's own refusals are counted too.
fn run<const S: usize, const A: usize, const H: usize, const HR: usize>(
    what: &str,
    firmware: bool,
    seed: u64,
    first: u64,
    cases: u64,
    mut check: impl FnMut(&Case<S, A, H, HR>, u64) -> Result<&'static str, String>,
) -> Hist {
    let pool = fuzz_gen::seed_pool::<S, A, H, HR>(seed);
    let mut hist = BTreeMap::new();
    for index in first..first + cases {
        let case = fuzz_gen::case::<S, A, H, HR>(seed, index, &pool);
        match check(&case, index) {
            Ok(key) => {
                *hist.entry((case.class, key)).or_insert(0) += 1;
                // The firmware's own refusals (decode says Truncated or something else).
                let own = if !firmware {
                    None
                } else if case.bytes.is_empty() {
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
                    .join(format!("fuzz_blob-{seed:#x}-{index}-hr{HR}.bin"));
                let _ = std::fs::write(&path, &case.bytes);
                panic!(
                    "fuzz case {index} of the {what} (seed {seed:#x}, \
                     replay with FAULTFLOW_FUZZ_SEED={seed:#x} FAULTFLOW_FUZZ_CASE={index}): \
                     {why}\nclass {:?}, ops {:?}, {} bytes (written to {})\nhex: {}",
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

fn print_histogram(hist: &Hist) {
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

/// The fuzzer must not degenerate into CRC failures: the CRC-fixed classes reach the checks
/// behind the CRC, and every reachable outcome is reached (`NeedsRetrieval` exactly when the
/// type has no retrieval network; the firmware's own errors with `firmware`).
fn assert_coverage(what: &str, hist: &Hist, cases: u64, hr: usize, firmware: bool) {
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
        "{what}: only {fixed_deep} of {fixed} CRC-fixed mutations got past the CRC"
    );
    let min = (cases / 2000).max(1);
    if firmware {
        for own in ["load_into Missing", "load_into TooLarge"] {
            assert!(count(&|_, w| w == own) > 0, "{what}: {own} never reached");
        }
    }
    let mut required = vec![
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
        "ContextMismatch",
    ];
    if hr == 0 {
        required.push("NeedsRetrieval");
    } else {
        let n = count(&|_, w| w == "NeedsRetrieval");
        assert_eq!(n, 0, "{what}: NeedsRetrieval with a retrieval network");
    }
    for v in required {
        let n = count(&|_, w| w == v);
        assert!(n >= min, "{what}: {v} reached {n} times (< {min})");
        if DEEP.iter().any(|d| v.starts_with(d)) {
            let n = count(&|c, w| w == v && c != Class::Fresh);
            assert!(n >= min, "{what}: {v} reached by mutations only {n} times");
        }
    }
}

#[test]
fn fuzz_blob_loaders() {
    let seed = env_u64("FAULTFLOW_FUZZ_SEED").unwrap_or(SEED);
    let mut nets = Nets {
        flow: Box::new(DeviceFlowNet::zeroed()),
        retrieval: Box::new(DeviceRetrievalNet::zeroed()),
    };
    let device = format!("device type (S={STATE} A={ACTION} H={HIDDEN} HR={RETRIEVAL_HIDDEN})");
    let twin = format!("twin type (HR={TWIN_HR}, decode only)");
    if let Some(index) = env_u64("FAULTFLOW_FUZZ_CASE") {
        // Replays case `index` of both types.
        let pool = fuzz_gen::seed_pool::<STATE, ACTION, HIDDEN, RETRIEVAL_HIDDEN>(seed);
        let case: DeviceCase = fuzz_gen::case(seed, index, &pool);
        println!(
            "case {index} of the {device}: class {:?}, ops {:?}, {} bytes\nhex: {}",
            case.class,
            case.ops,
            case.bytes.len(),
            hex(&case.bytes)
        );
        run(&device, true, seed, index, 1, |c, i| check(c, i, &mut nets));
        run(&twin, false, seed, index, 1, |c, _| check_twin(c));
        return;
    }
    let cases = env_u64("FAULTFLOW_FUZZ_CASES").unwrap_or(CI_CASES);
    let twin_cases = cases / TWIN_SHARE;
    let t = std::time::Instant::now();
    let hist = run(&device, true, seed, 0, cases, |c, i| check(c, i, &mut nets));
    let secs = t.elapsed().as_secs_f64();
    println!("{cases} cases of seed {seed:#x} in {secs:.1} s, {device}: no panic, loaders agree:");
    print_histogram(&hist);
    let t = std::time::Instant::now();
    let twin_hist = run(&twin, false, seed, 0, twin_cases, |c, _| check_twin(c));
    let secs = t.elapsed().as_secs_f64();
    println!("{twin_cases} cases of seed {seed:#x} in {secs:.1} s, {twin}: no panic:");
    print_histogram(&twin_hist);

    assert_coverage(&device, &hist, cases, RETRIEVAL_HIDDEN, true);
    assert_coverage(&twin, &twin_hist, twin_cases, TWIN_HR, false);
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
    // A blob of the device type with a form: a checked-in one if one matches, else fresh.
    let blob = fuzz_gen::checked_in_blobs()
        .into_iter()
        .map(|(_, b)| b)
        .find(|b| {
            fuzz_gen::peek(b).is_ok_and(|(h, _)| h.version >= 2 && h.dims == DeviceBundle::DIMS)
        })
        .unwrap_or_else(|| {
            let mut b = fuzz_gen::random_bundle::<STATE, ACTION, HIDDEN, RETRIEVAL_HIDDEN>(
                &mut faultflow_core::SplitMix64::new(213),
                false,
            );
            b.sampler = SamplerParams::DEFAULT;
            b.form = FlowForm::LOG_RESIDUAL;
            fuzz_gen::encode(&b)
        });
    let (mut h, head_len) = fuzz_gen::peek(&blob).unwrap();
    // The header of case 213 (its sampler and form; without a retrieval network the form
    // must take observed parents).
    h.sampler.action_low = -f32::MAX;
    h.sampler.action_high = f32::MAX;
    h.sampler.explore_candidates = 79;
    h.sampler.eval_candidates = 509;
    h.sampler.flow_actions = 16;
    h.sampler.reward_shift = -1.1530167;
    h.form = FlowForm {
        terminal_beta: 1e-45,
        ..if RETRIEVAL_HIDDEN == 0 {
            FlowForm::LOG_RESIDUAL
        } else {
            FlowForm::REFERENCE
        }
    };
    let layout = fuzz_gen::layout_of(h.version);
    let body = &blob[head_len..blob.len() - 4];
    let bad = fuzz_gen::assemble(&fuzz_gen::encode_header(&h, layout), body);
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
    let ok = fuzz_gen::assemble(&fuzz_gen::encode_header(&h, layout), body);
    assert!(DeviceBundle::decode(&ok).is_ok());
    assert!(load_into(&ok, &mut nets.flow, &mut nets.retrieval, Target::Both).is_ok());

    let setup = SimSetup {
        seed: 3,
        fault: FaultSpec::parse("actuator").unwrap(),
        fault_at_episode: None,
        nan_at_tick: None,
        drive_lag: 0,
        fault_at_tick: 0,
        announce: true,
    };
    let mut board = SimBoard::new(setup, &bad, |_: &Event| {}).unwrap();
    // Persistence off: the refusal must not depend on how the flash writes are sized for
    // the device's networks.
    let mut fw = Box::new(Firmware::new(FirmwareConfig {
        persist: false,
        ..FirmwareConfig::DEFAULT
    }));
    let why = fw.boot(&mut board).expect_err("booted");
    assert_eq!(
        why,
        SafeReason::Blob(BlobError::Bundle(BundleError::Malformed))
    );
    assert_eq!(fw.mode(), Mode::Safe(why));
}
