//! One ALP-GMM refit: EM fits with k = 2..=10 (full covariance) on 250 points of dimension 6
//! (task dimension 5 + ALP), keeping the lowest AIC. Prints the median of several refits and
//! its ratio to the scikit-learn reference (~250 ms for the same refit on this kind of machine,
//! one thread).
//!
//! Build and run: `cargo build --workspace --examples && target/debug/examples/bench_alp_gmm`.

use std::time::Instant;

use moc_plugins::teachers::gmm::{Criterion, EmOptions, fit_best};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SKLEARN_REFERENCE_MS: f64 = 250.0;

fn main() {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    // Tasks in [0, 1]^5; ALP high in one corner of the task space, as during a run.
    let data: Vec<Vec<f64>> = (0..250)
        .map(|_| {
            let mut x: Vec<f64> = (0..5).map(|_| rng.random::<f64>()).collect();
            let alp = if x[0] > 0.7 && x[1] < 0.4 { 0.3 } else { 0.02 } * rng.random::<f64>();
            x.push(alp);
            x
        })
        .collect();
    let runs = 9;
    let mut times = vec![];
    let mut chosen = 0;
    for _ in 0..runs {
        let start = Instant::now();
        let (gmm, _) = fit_best(
            &data,
            2..=10,
            Criterion::Aic,
            &EmOptions::default(),
            &mut rng,
        )
        .expect("a fit succeeds");
        times.push(start.elapsed().as_secs_f64() * 1e3);
        chosen = gmm.k();
    }
    times.sort_by(f64::total_cmp);
    let median = times[runs / 2];
    println!(
        "alp-gmm refit (250 points, dim 6, k 2..=10, AIC; best k {chosen}): median {median:.1} ms \
         over {runs} runs (min {:.1}, max {:.1}); sklearn reference {SKLEARN_REFERENCE_MS:.0} ms; \
         ratio {:.3}",
        times[0],
        times[runs - 1],
        median / SKLEARN_REFERENCE_MS
    );
}
