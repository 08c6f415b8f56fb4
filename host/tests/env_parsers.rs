//! Hostile input to the env-name and arm-file parsers: a seeded stream of random and mutated
//! inputs, each of which must parse or be refused — never a panic, never a hang — and every
//! accepted input must describe a simulable arm that prints back to itself.

use faultflow_core::{FaultSpec, ReacherParams, SplitMix64};
use faultflow_host::arm::ArmFile;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::time::{Duration, Instant};

const H: ReacherParams = ReacherParams::HEALTHY;

const NAMES: &[&str] = &[
    "normal",
    "rom",
    "damping@0.5",
    "actuator~100",
    "structural@0.5~20000+damping",
    "rom-xml",
    "damping-xml@0.3~50",
    "actuator-xml+structural-xml",
    "structural-l-xml",
    "gear[0]=150",
    "damping=10",
    "damping=2,7",
    "range[1]=-0.5:0.5",
    "range[0]=none",
    "link_radius=0.1",
    "bend=-30deg",
    "kink=0.5:90deg",
    "fingertip_pos=0.12,0.01",
    "solimp[2]=0.002+solref=0.03,1",
    "frame_skip=3+timestep=0.005",
    "density=1.5e+3+armature[1]=0.5",
    "targets=reachable",
    "rom+targets=reachable",
];

/// Characters the grammar gives meaning to, plus some it does not.
const ALPHABET: &[u8] = b"+@~=[]:,.-_e0123456789 adegimnorstuxyz\t\"'{}#\\\xc3\xa9";

fn mutate(rng: &mut SplitMix64, seed: &[u8]) -> Vec<u8> {
    let mut s = seed.to_vec();
    let edits = 1 + (rng.next() % 4) as usize;
    for _ in 0..edits {
        let pick = |rng: &mut SplitMix64, n: usize| (rng.next() % n.max(1) as u64) as usize;
        let c = ALPHABET[pick(rng, ALPHABET.len())];
        match rng.next() % 5 {
            0 if !s.is_empty() => {
                let i = pick(rng, s.len());
                s.remove(i);
            }
            1 => {
                let i = pick(rng, s.len() + 1);
                s.insert(i, c);
            }
            2 if !s.is_empty() => {
                let i = pick(rng, s.len());
                s[i] = c;
            }
            3 => {
                // Splice in part of another seed.
                let other = NAMES[pick(rng, NAMES.len())].as_bytes();
                let a = pick(rng, other.len());
                let i = pick(rng, s.len() + 1);
                s.splice(i..i, other[a..].iter().copied());
            }
            _ => {
                let n = pick(rng, 12);
                s = (0..n)
                    .map(|_| ALPHABET[pick(rng, ALPHABET.len())])
                    .collect();
            }
        }
    }
    s
}

/// Runs `check` on `n` inputs made by `make`; returns (accepted, slowest input).
fn hammer(
    n: usize,
    mut make: impl FnMut(usize) -> String,
    check: impl Fn(&str) -> bool,
) -> (usize, Duration) {
    let mut accepted = 0;
    let mut slowest = Duration::ZERO;
    for i in 0..n {
        let input = make(i);
        let t = Instant::now();
        let ok = catch_unwind(AssertUnwindSafe(|| check(&input)))
            .unwrap_or_else(|_| panic!("input {i} panicked: {input:?}"));
        slowest = slowest.max(t.elapsed());
        accepted += ok as usize;
    }
    (accepted, slowest)
}

#[test]
fn env_names_never_panic() {
    let mut rng = SplitMix64::new(14);
    let n = 120_000;
    let (accepted, slowest) = hammer(
        n,
        |i| {
            let seed = NAMES[i % NAMES.len()].as_bytes();
            String::from_utf8_lossy(&mutate(&mut rng, seed)).into_owned()
        },
        |name| match FaultSpec::parse(name) {
            Ok(spec) => {
                // Accepted specs are simulable and print back to themselves.
                assert_eq!(spec.check(&H), Ok(()), "{name:?}");
                let text = spec.to_string();
                let again = FaultSpec::parse(&text)
                    .unwrap_or_else(|e| panic!("{name:?} printed as {text:?}: {e}"));
                assert_eq!(again, spec, "{name:?} printed as {text:?}");
                true
            }
            Err(e) => {
                let msg = e.in_context(name).to_string();
                assert!(!msg.is_empty() && !msg.contains('\n'), "{name:?}: {msg:?}");
                false
            }
        },
    );
    eprintln!("env names: {n} inputs, {accepted} accepted, slowest {slowest:?}");
    assert!(accepted > 1_000 && accepted < n, "{accepted}");
    assert!(slowest < Duration::from_secs(1), "{slowest:?}");
}

const ARMS_JSON: &[&str] = &[
    r#"{"link_radius": 0.1}"#,
    r#"{"damping": [10, 10], "gear": [50, 50]}"#,
    r#"{"joint_range": [null, [-0.5, 0.5]], "link1_kink": [0.5, 1.5707963267948966]}"#,
    r#"{"fingertip_pos_in_link1": [0.0777817459305, 0.0777817459305], "link1_bend_rad": 0.785398163397}"#,
    r#"{"armature": [1, 0.5], "density": 2000, "frame_skip": 3, "solimp": [0.9, 0.95, 0.001, 0.5, 2]}"#,
];

const ARMS_TOML: &[&str] = &[
    "link_radius = 0.1\n",
    "damping = [10.0, 10.0]\ngear = [50.0, 50.0]\n",
    "joint_range = [\"none\", [-0.5, 0.5]]\nlink1_kink = [0.5, 1.5]\n",
    "link1_bend = 0.5\nfingertip_pos = [0.12, 0.0]\ntimestep = 0.005\n",
];

fn check_arm(parsed: anyhow::Result<ArmFile>, input: &str) -> bool {
    match parsed.and_then(|f| f.apply(&H)) {
        Ok(p) => {
            assert_eq!(p.validate(), Ok(()), "{input:?}");
            // An accepted arm becomes edits that rebuild exactly it.
            let spec = FaultSpec::between(&H, &p).unwrap_or_else(|e| panic!("{input:?}: {e}"));
            assert_eq!(spec.params_at(&H, 0), p, "{input:?}");
            true
        }
        Err(e) => {
            let msg = format!("{e:#}");
            assert!(!msg.is_empty() && !msg.contains('\n'), "{input:?}: {msg:?}");
            false
        }
    }
}

#[test]
fn arm_files_never_panic() {
    let mut rng = SplitMix64::new(41);
    let n = 60_000;
    let (accepted_json, slow_json) = hammer(
        n,
        |i| {
            let seed = ARMS_JSON[i % ARMS_JSON.len()].as_bytes();
            String::from_utf8_lossy(&mutate(&mut rng, seed)).into_owned()
        },
        |text| check_arm(ArmFile::from_json(text), text),
    );
    let (accepted_toml, slow_toml) = hammer(
        n,
        |i| {
            let seed = ARMS_TOML[i % ARMS_TOML.len()].as_bytes();
            String::from_utf8_lossy(&mutate(&mut rng, seed)).into_owned()
        },
        |text| check_arm(ArmFile::from_toml(text), text),
    );
    eprintln!(
        "arm files: {n} JSON ({accepted_json} accepted, slowest {slow_json:?}), \
         {n} TOML ({accepted_toml} accepted, slowest {slow_toml:?})"
    );
    assert!(accepted_json > 100 && accepted_toml > 100);
    assert!(slow_json.max(slow_toml) < Duration::from_secs(1));
}
