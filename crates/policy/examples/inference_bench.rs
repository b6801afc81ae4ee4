//! ONNX inference latency of one policy, as the controller runs it (1 x 509 -> 12, one
//! intra-op thread): p50 / p99 / max over N runs, back to back ("hot") and with a pause
//! between runs as in the 50 Hz loop ("paced": caches and the core go cold in between).
//!   ORT_DYLIB_PATH=... cargo run --release -p loco-policy --example inference_bench -- [ONNX] [N]
use std::time::{Duration, Instant};

use loco_policy::{OnnxPolicy, OBS_DIM};

fn percentiles(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.99), *v.last().unwrap())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).cloned().unwrap_or_else(|| "policies/flat.onnx".into());
    let n: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(2000);
    let mut policy = OnnxPolicy::load(std::path::Path::new(&path), 1).expect("load the policy");
    let obs: Vec<f32> = (0..OBS_DIM).map(|i| ((i * 7919) % 1000) as f32 / 1000.0 - 0.5).collect();
    // (label, pause between runs, spin instead of sleeping, an untimed run this long
    // before the timed one, spinning in between)
    let lead = |us: u64| Some(Duration::from_micros(us));
    let modes = [
        ("hot", Duration::ZERO, false, None),
        ("paced 20 ms, sleeping", Duration::from_millis(20), false, None),
        ("paced 20 ms, spinning", Duration::from_millis(20), true, None),
        ("paced 20 ms, sleeping, a warm-up run just before", Duration::from_millis(20), false, lead(0)),
        ("paced 20 ms, sleeping, a warm-up run 0.2 ms before", Duration::from_millis(20), false, lead(200)),
        ("paced 20 ms, sleeping, a warm-up run 1 ms before", Duration::from_millis(20), false, lead(1000)),
        ("paced 20 ms, sleeping, a warm-up run 3 ms before", Duration::from_millis(20), false, lead(3000)),
    ];
    let spin_for = |d: Duration| {
        let until = Instant::now() + d;
        while Instant::now() < until {
            std::hint::spin_loop();
        }
    };
    for (label, pause, spin, warm_up) in modes {
        let runs = if pause.is_zero() { n } else { n.min(500) };
        let mut us = Vec::with_capacity(runs);
        for _ in 0..runs {
            if spin {
                spin_for(pause);
            } else if !pause.is_zero() {
                std::thread::sleep(pause);
            }
            if let Some(lead) = warm_up {
                policy.run(&obs).expect("run");
                spin_for(lead);
            }
            let t = Instant::now();
            let a = policy.run(&obs).expect("run");
            us.push(t.elapsed().as_secs_f64() * 1e6);
            assert_eq!(a.len(), 12);
        }
        let (p50, p99, max) = percentiles(us);
        println!("{path} {label}: {runs} runs, p50 {p50:.1} us, p99 {p99:.1} us, max {max:.1} us");
    }
}
