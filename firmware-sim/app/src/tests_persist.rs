//! Persisted weights: the NOR model, the slot format, the commit protocol under power cuts at
//! every byte, corrupt slots, sequence numbers, a new factory blob, and the firmware's round
//! trip (adapt → write → reboot).

use crate::blob;
use crate::event::Event;
use crate::firmware::{Firmware, FirmwareConfig};
use crate::persist::{
    self, COMMIT, Cut, CutFlash, DeviceFlash, Flash, FlashError, HEADER_LEN, RamFlash, SlotError,
    SlotHeader, SlotWriter, WriteProgress,
};
use crate::sim::SimBoard;
use crate::status::{BootSource, Mode, SafeReason};
use crate::tests::{blob, factory_flow, fast_cfg, setup};
use faultflow_core::device::{DeviceFlowNet, EPISODE_LEN};
use faultflow_core::nn::FlowNet;
use faultflow_core::{Params, SplitMix64};
use std::boxed::Box;
use std::vec::Vec;

const BUDGET: usize = crate::firmware::PERSIST_BYTES_DEFAULT as usize;

fn bits<P: Params<f32>>(p: &P) -> Vec<u32> {
    (0..P::BLOCKS)
        .flat_map(|i| p.block(i).iter().map(|x| x.to_bits()))
        .collect()
}

fn perturbed<P: Params<f32> + Clone>(base: &P, k: f32) -> P {
    let mut n = base.clone();
    for i in 0..P::BLOCKS {
        for (j, x) in n.block_mut(i).iter_mut().enumerate() {
            *x += k * 1e-3 * (1.0 + (j % 7) as f32);
        }
    }
    n
}

fn fingerprint(b: &[u8]) -> u32 {
    blob::fingerprint(b).expect("fingerprint")
}

fn write<P: Params<f32>>(
    flash: &mut dyn Flash,
    fp: u32,
    newest: Option<(u8, u32)>,
    net: &P,
) -> (u8, u32) {
    let mut w = SlotWriter::new();
    w.reset(fp, newest);
    w.write_all(flash, net, BUDGET).expect("write")
}

fn new_flash() -> Box<DeviceFlash> {
    Box::new(DeviceFlash::new())
}

/// What a boot did.
struct Booted {
    mode: Mode,
    source: BootSource,
    flow: Vec<u32>,
    rejected: Vec<(u8, SlotError)>,
    restored: Option<(u8, u32)>,
}

/// Boots `fw` (its flow network poisoned first, so every weight must come from the boot) on a
/// board with `blob` and `flash`.
fn reboot<F: Flash>(fw: &mut Firmware, b: &[u8], flash: F) -> Booted {
    fw.adapter_mut().flow.fill(f32::NAN);
    let mut rejected = Vec::new();
    let mut restored = None;
    let mut board = SimBoard::new(setup(None), b, |e: &Event| match e {
        Event::SlotRejected { slot, reason } => rejected.push((*slot, *reason)),
        Event::Restored { slot, seq } => restored = Some((*slot, *seq)),
        _ => {}
    })
    .expect("board")
    .with_flash(flash);
    let r = fw.boot(&mut board);
    drop(board);
    assert_eq!(r, Ok(()), "boot failed");
    assert_eq!(bits(&fw.adapter().flow), bits(fw.last_good()));
    Booted {
        mode: fw.mode(),
        source: fw.boot_source(),
        flow: bits(&fw.adapter().flow),
        rejected,
        restored,
    }
}

#[test]
fn ram_flash_has_nor_semantics() {
    let mut f = RamFlash::<16>::new();
    let mut buf = [0u8; 4];
    f.read(1, 12, &mut buf).expect("read");
    assert_eq!(buf, [0xFF; 4]);
    f.program(1, 12, &[0x0F, 0xF0, 0xFF, 0x00])
        .expect("program");
    // Clearing more bits is fine; setting one back is not, and changes nothing.
    f.program(1, 12, &[0x0E, 0xF0, 0xFF, 0x00])
        .expect("clear more");
    assert_eq!(
        f.program(1, 12, &[0x00, 0xF1, 0x00, 0x00]),
        Err(FlashError::NotErased)
    );
    f.read(1, 12, &mut buf).expect("read");
    assert_eq!(buf, [0x0E, 0xF0, 0xFF, 0x00]);
    assert_eq!(f.slot(0), &[0xFF; 16], "the other slot was touched");
    assert_eq!(f.program(1, 14, &[0; 3]), Err(FlashError::OutOfRange));
    assert_eq!(f.program(2, 0, &[0]), Err(FlashError::OutOfRange));
    assert_eq!(f.read(0, usize::MAX, &mut buf), Err(FlashError::OutOfRange));
    f.erase(1).expect("erase");
    assert_eq!(f.slot(1), &[0xFF; 16]);
}

#[test]
fn header_round_trip_and_every_bit_flip_is_refused() {
    let h = SlotHeader {
        seq: 7,
        payload_len: 4 * 49,
        payload_crc: 0x1234_5678,
        fingerprint: 0xDEAD_BEEF,
    };
    let raw = h.encode();
    assert_eq!(SlotHeader::decode(&raw), Ok(h));
    assert_eq!(
        SlotHeader::decode(&[0xFF; HEADER_LEN]),
        Err(SlotError::Empty)
    );
    for bit in 0..8 * HEADER_LEN {
        let mut bad = raw;
        bad[bit / 8] ^= 1 << (bit % 8);
        assert!(
            SlotHeader::decode(&bad).is_err(),
            "flip of bit {bit} accepted"
        );
    }
    // Every byte of the commit word has a zero bit: a partly programmed one never matches.
    assert!(COMMIT.to_le_bytes().iter().all(|&b| b != 0xFF));
}

/// Cuts power at every step (or every `stride`-th, plus the erase and every header step) of a
/// write of `new` onto `base`, reboots with `boot` and checks the weights are exactly the old
/// ones — or, only when the cut hit the very last byte partially, the new ones. Returns the
/// number of cuts tried.
#[allow(clippy::too_many_arguments)]
fn sweep<P: Params<f32>, const N: usize>(
    base: &RamFlash<N>,
    fp: u32,
    newest: Option<(u8, u32)>,
    new: &P,
    old: &[u32],
    modes: &[Cut],
    stride: u64,
    mut boot: impl FnMut(&mut RamFlash<N>) -> Vec<u32>,
) -> usize {
    let new_bits = bits(new);
    assert_ne!(new_bits, old, "test needs different weights");
    let mut probe = CutFlash::new(base.clone(), u64::MAX, Cut::Clean, 0);
    write(&mut probe, fp, newest, new);
    let total = probe.steps;
    assert_eq!(total as usize, 1 + 4 * new.param_count() + HEADER_LEN);
    assert_eq!(boot(&mut probe.inner), new_bits, "uncut write not booted");
    let mut cuts = 0;
    for k in 0..total {
        if !(k % stride == 0 || k + HEADER_LEN as u64 >= total) {
            continue;
        }
        for &mode in modes {
            let mut cf = CutFlash::new(base.clone(), k, mode, k ^ 0x5EED);
            let mut w = SlotWriter::new();
            w.reset(fp, newest);
            let r = w.write_all(&mut cf, new, BUDGET);
            assert!(cf.is_cut(), "cut {k} not reached");
            if mode != Cut::Silent {
                assert_eq!(r, Err(FlashError::PowerLost), "cut {k} {mode:?}");
            }
            let got = boot(&mut cf.inner);
            let may_be_new = mode == Cut::Partial && k + 1 == total;
            if got != old {
                assert!(
                    may_be_new && got == new_bits,
                    "cut at step {k}/{total} ({mode:?}) booted other weights"
                );
            }
            cuts += 1;
        }
    }
    cuts
}

type Small = FlowNet<f32, 4, 2, 8>;

/// The generic code on a small network: every cut point of a first, second and third write
/// (the third erases a valid older slot), clean, partial and silent cuts.
#[test]
fn small_net_power_cut_at_every_byte() {
    let mut rng = SplitMix64::new(11);
    let mut factory = Small::zeroed();
    factory.init(&mut rng);
    let fp = 0xABCD_0001;
    let w1 = perturbed(&factory, 1.0);
    let w2 = perturbed(&factory, 2.0);
    let w3 = perturbed(&factory, 3.0);
    let boot = |img: &mut RamFlash<1024>| {
        let mut net = factory.clone();
        let mut scratch = Small::zeroed();
        persist::restore(img, fp, &mut net, &mut scratch);
        bits(&net)
    };
    let modes = [Cut::Clean, Cut::Partial, Cut::Silent];
    let erased = RamFlash::<1024>::new();
    let mut cuts = sweep(&erased, fp, None, &w1, &bits(&factory), &modes, 1, boot);
    let mut one = erased.clone();
    assert_eq!(write(&mut one, fp, None, &w1), (0, 1));
    cuts += sweep(&one, fp, Some((0, 1)), &w2, &bits(&w1), &modes, 1, boot);
    let mut two = one.clone();
    assert_eq!(write(&mut two, fp, Some((0, 1)), &w2), (1, 2));
    cuts += sweep(&two, fp, Some((1, 2)), &w3, &bits(&w2), &modes, 1, boot);
    let steps = 1 + 4 * Small::PARAMS + HEADER_LEN;
    assert_eq!(cuts, 3 * 3 * steps);
}

/// THE power-cut test on the device network and the real firmware boot: a first write (old =
/// factory), a second (old = slot 0) and a third (erases the valid older slot 0; old = slot
/// 1); clean and partial cuts at every step (the erase, every payload and header byte);
/// every boot must come up controlling, with the old or the new weights exactly.
#[test]
fn device_power_cut_during_a_slot_write() {
    let b = blob(21);
    let fp = fingerprint(&b);
    let factory = factory_flow(&b);
    let w1 = perturbed(&factory, 1.0);
    let w2 = perturbed(&factory, -2.0);
    let w3 = perturbed(&factory, 3.0);
    let mut fw = Box::new(Firmware::new(FirmwareConfig::DEFAULT));
    let mut boot = |img: &mut DeviceFlash| {
        let r = reboot(&mut fw, &b, img);
        assert_eq!(r.mode, Mode::Control);
        r.flow
    };
    let modes = [Cut::Clean, Cut::Partial];
    let erased = new_flash();
    let mut cuts = sweep(
        &*erased,
        fp,
        None,
        &w1,
        &bits(&factory),
        &modes,
        1,
        &mut boot,
    );
    let mut one = erased.clone();
    write(&mut *one, fp, None, &w1);
    cuts += sweep(
        &*one,
        fp,
        Some((0, 1)),
        &w2,
        &bits(&w1),
        &modes,
        1,
        &mut boot,
    );
    let mut two = one.clone();
    write(&mut *two, fp, Some((0, 1)), &w2);
    cuts += sweep(
        &*two,
        fp,
        Some((1, 2)),
        &w3,
        &bits(&w2),
        &modes,
        1,
        &mut boot,
    );
    // 15,941 steps per write (erase, 15,908 payload bytes at H 56, 32 header bytes) × 2
    // modes × 3.
    assert_eq!(cuts, 3 * 2 * (1 + 4 * DeviceFlowNet::PARAMS + HEADER_LEN));
}

/// A firmware that refreshes last-good every 2 episodes and writes every refresh to flash.
fn snapshot_often() -> FirmwareConfig {
    FirmwareConfig {
        guard_window: 2,
        snapshot_every: 2,
        persist_every: 0,
        ..fast_cfg()
    }
}

#[test]
fn adapted_weights_survive_a_reboot() {
    let b = blob(4);
    let cfg = snapshot_often();
    let mut flash = new_flash();
    let mut written = Vec::new();
    {
        let mut events = Vec::new();
        let mut board = SimBoard::new(setup(Some(4)), &b, |e: &Event| {
            if matches!(e, Event::Persisted { .. } | Event::PersistStarted { .. }) {
                events.push(*e);
            }
        })
        .expect("board")
        .with_flash(&mut *flash);
        let mut fw = Box::new(Firmware::new(cfg));
        fw.boot(&mut board).expect("boot");
        assert_eq!(fw.boot_source(), BootSource::Factory);
        let mut writes = 0;
        for _ in 0..14 * EPISODE_LEN {
            fw.tick(&mut board);
            if fw.counters().persist_writes > writes {
                writes = fw.counters().persist_writes;
                // The write just committed what last-good holds now.
                written.push(fw.last_good().clone());
            }
            if writes == 2 {
                break;
            }
        }
        assert_eq!(fw.mode(), Mode::Adapting);
        assert_eq!(writes, 2, "{:?}", fw.counters());
        assert_eq!(fw.counters().persist_failures, 0);
        assert!(!fw.persisting());
        assert_eq!(
            events,
            [
                Event::PersistStarted { slot: 0, seq: 1 },
                Event::Persisted { slot: 0, seq: 1 },
                Event::PersistStarted { slot: 1, seq: 2 },
                Event::Persisted { slot: 1, seq: 2 },
            ]
        );
    }
    assert_ne!(
        bits(&written[1]),
        bits(&factory_flow(&b)),
        "nothing adapted"
    );
    // A fresh firmware on the same flash boots the newest write, bit for bit.
    let mut fresh = Box::new(Firmware::new(cfg));
    let r = reboot(&mut fresh, &b, &mut *flash);
    assert_eq!(r.source, BootSource::Slot { slot: 1, seq: 2 });
    assert_eq!(r.restored, Some((1, 2)));
    assert_eq!(r.flow, bits(&written[1]));
    assert!(r.rejected.is_empty());
    assert_eq!(r.mode, Mode::Control);
    // Persistence off: the same flash is ignored.
    let mut off = Box::new(Firmware::new(FirmwareConfig {
        persist: false,
        ..cfg
    }));
    let r = reboot(&mut off, &b, &mut *flash);
    assert_eq!(r.source, BootSource::Factory);
    assert_eq!(r.flow, bits(&factory_flow(&b)));
}

#[test]
fn a_failed_write_never_stops_control() {
    let b = blob(4);
    let cfg = snapshot_often();
    // Power "cut" 3,000 bytes into the first write: the flash refuses everything after.
    let mut cut = CutFlash::new(DeviceFlash::new(), 3_000, Cut::Clean, 1);
    let mut failed = Vec::new();
    let mut board = SimBoard::new(setup(Some(4)), &b, |e: &Event| {
        if let Event::PersistFailed { slot, error } = e {
            failed.push((*slot, *error));
        }
    })
    .expect("board")
    .with_flash(&mut cut);
    let mut fw = Box::new(Firmware::new(cfg));
    fw.boot(&mut board).expect("boot");
    for _ in 0..10 * EPISODE_LEN {
        fw.tick(&mut board);
    }
    assert_eq!(fw.mode(), Mode::Adapting);
    assert_eq!(fw.counters().persist_writes, 0);
    assert!(fw.counters().persist_failures >= 1);
    assert_eq!(failed.first(), Some(&(0, FlashError::PowerLost)));
    let mut fresh = Box::new(Firmware::new(cfg));
    let r = reboot(&mut fresh, &b, &mut cut.inner);
    assert_eq!(r.source, BootSource::Factory);
    assert_eq!(r.mode, Mode::Control);
}

/// Rewrites slot `slot`'s header with `edit` applied (CRCs recomputed).
fn rewrite_header(flash: &mut DeviceFlash, slot: usize, edit: impl FnOnce(&mut SlotHeader)) {
    let mut raw = [0u8; HEADER_LEN];
    raw.copy_from_slice(&flash.slot(slot)[..HEADER_LEN]);
    let mut h = SlotHeader::decode(&raw).expect("valid header");
    edit(&mut h);
    flash.slot_mut(slot)[..HEADER_LEN].copy_from_slice(&h.encode());
}

#[test]
fn corrupt_slots_are_ignored() {
    let b = blob(22);
    let fp = fingerprint(&b);
    let factory = factory_flow(&b);
    let w1 = perturbed(&factory, 1.0);
    let w2 = perturbed(&factory, 2.0);
    let mut good = new_flash();
    write(&mut *good, fp, None, &w1);
    let mut fw = Box::new(Firmware::new(FirmwareConfig::DEFAULT));
    assert_eq!(reboot(&mut fw, &b, &mut *good.clone()).flow, bits(&w1));

    type Corrupt = fn(&mut DeviceFlash);
    let cases: [(&str, Corrupt, SlotError); 8] = [
        (
            "payload bit",
            |f| f.slot_mut(0)[HEADER_LEN + 1234] ^= 0x04,
            SlotError::PayloadCrc,
        ),
        (
            "header bit (seq)",
            |f| f.slot_mut(0)[9] ^= 0x01,
            SlotError::HeaderCrc,
        ),
        ("magic", |f| f.slot_mut(0)[0] ^= 0x80, SlotError::BadMagic),
        (
            "commit word",
            |f| f.slot_mut(0)[30] ^= 0x02,
            SlotError::Uncommitted,
        ),
        (
            "other factory",
            |f| rewrite_header(f, 0, |h| h.fingerprint ^= 1),
            SlotError::OtherFactory,
        ),
        (
            "length",
            |f| rewrite_header(f, 0, |h| h.payload_len -= 4),
            SlotError::Length,
        ),
        (
            "huge length",
            |f| rewrite_header(f, 0, |h| h.payload_len = u32::MAX),
            SlotError::Length,
        ),
        (
            "NaN weight, CRC recomputed",
            |f| {
                let at = HEADER_LEN + 4 * 100;
                f.slot_mut(0)[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
                let end = HEADER_LEN + 4 * DeviceFlowNet::PARAMS;
                let crc =
                    crc::Crc::<u32>::new(&crc::CRC_32_ISCSI).checksum(&f.slot(0)[HEADER_LEN..end]);
                rewrite_header(f, 0, |h| h.payload_crc = crc);
            },
            SlotError::NonFinite,
        ),
    ];
    for (name, corrupt, reason) in cases {
        // Alone: falls back to the factory blob.
        let mut f = good.clone();
        corrupt(&mut f);
        let r = reboot(&mut fw, &b, &mut *f);
        assert_eq!(r.mode, Mode::Control, "{name}");
        assert_eq!(r.source, BootSource::Factory, "{name}");
        assert_eq!(r.flow, bits(&factory), "{name}");
        assert_eq!(r.rejected, [(0, reason), (1, SlotError::Empty)], "{name}");
        assert!(fw.counters().slots_invalid > 0);
        // With an older valid slot beside it: falls back to that one. (Slot 0 holds w1 as
        // seq 1; write w2 as seq 2 into slot 1, corrupt slot 1.)
        let mut f = good.clone();
        write(&mut *f, fp, Some((0, 1)), &w2);
        let moved: Vec<u8> = f.slot(1).to_vec();
        let mut g = good.clone();
        g.slot_mut(0).copy_from_slice(&moved);
        corrupt(&mut g); // slot 0 now holds the corrupted seq-2 copy
        g.slot_mut(1).copy_from_slice(good.slot(0)); // slot 1 the valid seq-1 copy
        let r = reboot(&mut fw, &b, &mut *g);
        assert_eq!(r.source, BootSource::Slot { slot: 1, seq: 1 }, "{name}");
        assert_eq!(r.flow, bits(&w1), "{name}");
    }
    // Garbage everywhere (random bytes in both slots): factory, no panic.
    let mut rng = SplitMix64::new(5);
    let mut junk = new_flash();
    for s in 0..2 {
        for x in junk.slot_mut(s).iter_mut() {
            *x = rng.next().to_le_bytes()[0];
        }
    }
    let r = reboot(&mut fw, &b, &mut *junk);
    assert_eq!((r.mode, r.source), (Mode::Control, BootSource::Factory));
}

#[test]
fn the_higher_sequence_number_wins() {
    let b = blob(23);
    let fp = fingerprint(&b);
    let factory = factory_flow(&b);
    let w1 = perturbed(&factory, 1.0);
    let w2 = perturbed(&factory, 2.0);
    let w3 = perturbed(&factory, 3.0);
    let mut f = new_flash();
    assert_eq!(write(&mut *f, fp, None, &w1), (0, 1));
    assert_eq!(write(&mut *f, fp, Some((0, 1)), &w2), (1, 2));
    let mut fw = Box::new(Firmware::new(FirmwareConfig::DEFAULT));
    let r = reboot(&mut fw, &b, &mut *f);
    assert_eq!(
        (r.source, r.flow),
        (BootSource::Slot { slot: 1, seq: 2 }, bits(&w2))
    );
    // The next write goes to the older slot 0 with seq 3 and wins.
    assert_eq!(write(&mut *f, fp, Some((1, 2)), &w3), (0, 3));
    let r = reboot(&mut fw, &b, &mut *f);
    assert_eq!(
        (r.source, r.flow),
        (BootSource::Slot { slot: 0, seq: 3 }, bits(&w3))
    );
    // Sequence numbers compare as numbers, not by slot: seq 1000 in slot 1 beats seq 3.
    rewrite_header(&mut f, 1, |h| h.seq = 1000);
    let r = reboot(&mut fw, &b, &mut *f);
    assert_eq!(
        (r.source, r.flow),
        (BootSource::Slot { slot: 1, seq: 1000 }, bits(&w2))
    );
    // At u32::MAX the writer refuses rather than wrap.
    let mut w = SlotWriter::new();
    w.reset(fp, Some((1, u32::MAX)));
    assert_eq!(
        w.start(&*f, DeviceFlowNet::PARAMS),
        Err(persist::StartError::SequenceExhausted)
    );
}

#[test]
fn a_new_factory_blob_ignores_old_slots() {
    let a = blob(24);
    let b = blob(25);
    assert_ne!(fingerprint(&a), fingerprint(&b));
    let w1 = perturbed(&factory_flow(&a), 1.0);
    let mut f = new_flash();
    write(&mut *f, fingerprint(&a), None, &w1);
    let mut fw = Box::new(Firmware::new(FirmwareConfig::DEFAULT));
    assert_eq!(reboot(&mut fw, &a, &mut *f).flow, bits(&w1));
    let r = reboot(&mut fw, &b, &mut *f);
    assert_eq!(r.source, BootSource::Factory);
    assert_eq!(r.flow, bits(&factory_flow(&b)));
    assert_eq!(r.mode, Mode::Control);
    assert_eq!(
        r.rejected,
        [(0, SlotError::OtherFactory), (1, SlotError::Empty)]
    );
}

#[test]
fn writer_respects_the_budget_and_restarts_on_a_new_snapshot() {
    let b = blob(26);
    let fp = fingerprint(&b);
    let factory = factory_flow(&b);
    let w1 = perturbed(&factory, 1.0);
    let w2 = perturbed(&factory, 2.0);
    let mut f = CutFlash::new(DeviceFlash::new(), u64::MAX, Cut::Clean, 0);
    let mut w = SlotWriter::new();
    w.reset(fp, None);
    assert_eq!(w.start(&f, DeviceFlowNet::PARAMS), Ok((0, 1)));
    assert_eq!(
        w.start(&f, DeviceFlowNet::PARAMS),
        Err(persist::StartError::Busy)
    );
    let mut calls = 0;
    let mut restarted = false;
    loop {
        let before = f.steps;
        let p = if restarted {
            w.step(&mut f, &w2, BUDGET)
        } else {
            w.step(&mut f, &w1, BUDGET)
        };
        calls += 1;
        assert!(f.steps - before <= BUDGET as u64, "budget exceeded");
        if calls == 10 && !restarted {
            // The snapshot changes half-way: the write starts over with the new one.
            w.restart();
            restarted = true;
            calls = 0;
            continue;
        }
        match p {
            WriteProgress::Running => {}
            WriteProgress::Done { slot, seq } => {
                assert_eq!((slot, seq), (0, 1));
                break;
            }
            other => panic!("{other:?}"),
        }
    }
    assert_eq!(calls, persist::write_steps(DeviceFlowNet::PARAMS, BUDGET));
    assert!(calls < EPISODE_LEN, "a write must fit in an episode");
    let mut net = factory.clone();
    let mut scratch = DeviceFlowNet::zeroed();
    let r = persist::restore(&f.inner, fp, &mut net, &mut scratch);
    assert_eq!(r.loaded, Some((0, 1)));
    assert_eq!(bits(&net), bits(&w2), "not the new snapshot alone");
    // A non-finite snapshot never commits.
    let mut bad = w1.clone();
    bad.set(3, f32::INFINITY);
    let mut g = DeviceFlash::new();
    let mut w = SlotWriter::new();
    w.reset(fp, None);
    assert_eq!(w.write_all(&mut g, &bad, BUDGET), Err(FlashError::Verify));
    // A budget too small for a write within an episode is a config error (safe mode).
    let cfg = FirmwareConfig {
        persist_bytes_per_tick: 64,
        ..FirmwareConfig::DEFAULT
    };
    let mut fw = Box::new(Firmware::new(cfg));
    let mut board = SimBoard::new(setup(None), &b, |_: &Event| {}).expect("board");
    assert!(matches!(fw.boot(&mut board), Err(SafeReason::Config(_))));
}
