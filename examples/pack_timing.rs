//! Times the packing generator: `cargo run --release --example pack_timing -- N`.
fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(5000);
    let t = std::time::Instant::now();
    let p = demcal::specimen::packing::pack(&demcal::specimen::packing::PackSpec {
        particles: n,
        ..Default::default()
    })
    .unwrap();
    println!(
        "n={n} iterations={} stages={} overlap={:.5} seconds={:.2}",
        p.iterations,
        p.stages,
        p.max_overlap_ratio,
        t.elapsed().as_secs_f64()
    );
}
