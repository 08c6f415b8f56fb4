// The core clock, measured: a chain of dependent f64 additions, which Zen 3 runs at one per
// three cycles (its FADD latency). `rustc -O clock.rs && ./clock`
use std::time::Instant;

fn main() {
    let n = 400_000_000u64;
    let mut x = std::hint::black_box(1.0f64);
    let d = std::hint::black_box(1e-300f64);
    for _ in 0..3 {
        let t = Instant::now();
        for _ in 0..n {
            x += d;
        }
        let s = t.elapsed().as_secs_f64();
        println!("{:.2} GHz (3 cycles per dependent add; x = {x})", 3.0 * n as f64 / s / 1e9);
    }
}
