//! Proves that acting and fine-tuning never touch the heap: a counting global allocator
//! counts allocations made on this thread while `select_action`, the replay ring and the
//! fine-tuning step (whole and sliced) run on the default device configuration.

use faultflow_core::device::{BATCH, DeviceAdapter, EPISODE_LEN, SELECT_CANDIDATES};
use faultflow_core::finetune::FineTuneConfig;
use faultflow_core::sampler::{ActionBox, SampleMode, select_action};
use faultflow_core::{SliceOutcome, SplitMix64};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator unchanged; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(|c| c.get())
}

#[test]
fn acting_and_fine_tuning_do_not_allocate() {
    // Setup may allocate (the adapter is boxed: 80 KB is a lot for a test thread's stack).
    let mut dev: Box<DeviceAdapter> = Box::new(DeviceAdapter::new());
    let mut rng = SplitMix64::new(1);
    dev.flow.init(&mut rng);
    dev.retrieval.init(&mut rng);
    // The device's form: it has no retrieval network, so the inflow is the observed parent.
    let mut cfg = FineTuneConfig::<f32, 2>::new();
    cfg.form = faultflow_core::FlowForm::LOG_RESIDUAL;
    let boxa = ActionBox::uniform(-1.0, 1.0);

    // Sanity: the counter works.
    let before = allocations();
    drop(std::hint::black_box(vec![1u8; 16]));
    assert!(allocations() > before, "counting allocator is not active");

    let start = allocations();
    // Record episodes with actions from the sampler.
    let mut obs = [0.1f32; 10];
    for ep in 0..(BATCH + 2) {
        dev.replay.begin_episode(&obs).unwrap();
        for t in 0..EPISODE_LEN {
            let mode = if t % 2 == 0 {
                SampleMode::Proportional
            } else {
                SampleMode::Argmax
            };
            let sel = select_action(
                &dev.flow,
                &mut dev.sampler,
                &obs,
                &boxa,
                SELECT_CANDIDATES,
                mode,
                &mut rng,
            )
            .unwrap();
            obs[(t + ep) % 10] += 0.01 * sel.action[0];
            let r = -0.1 * (t as f32 / EPISODE_LEN as f32);
            dev.replay.record(&sel.action, r, &obs).unwrap();
        }
    }
    // A whole step, then a sliced one.
    let d = &mut *dev;
    d.tuner
        .step(&cfg, &mut d.flow, &mut d.retrieval, &d.replay, &mut rng)
        .unwrap();
    d.tuner.begin(&cfg, &d.replay, &mut rng).unwrap();
    let mut slices = 0;
    while let SliceOutcome::Running { .. } = d
        .tuner
        .run_slice(&cfg, &mut d.flow, &mut d.retrieval, &d.replay, 2_000_000)
        .unwrap()
    {
        slices += 1;
    }
    let used = allocations() - start;
    assert!(slices > 5, "the step really ran in slices ({slices})");
    assert_eq!(
        used, 0,
        "{used} heap allocations while acting and fine-tuning"
    );
}
