use std::time::Instant;
fn main() {
    for &(m, n, k, ld, acc) in &[(64usize, 256usize, 512usize, 256usize, false), (64, 256, 512, 256, true), (64, 256, 768, 256, false), (64, 256, 36, 512, false), (64, 256, 6, 512, false), (64, 256, 192, 768, false), (64, 192, 256, 192, false)] {
        let a = vec![0.5f32; m * k];
        let b = vec![0.25f32; k * n];
        let mut c = vec![0.0f32; m * ld];
        for _ in 0..200 { dlo::model::fast::ops::matmul(m, n, k, &a, k, false, &b, n, false, &mut c, ld, acc); }
        let mut ts = vec![];
        for _ in 0..2000 { let t = Instant::now(); dlo::model::fast::ops::matmul(m, n, k, &a, k, false, &b, n, false, &mut c, ld, acc); ts.push(t.elapsed().as_secs_f64()); }
        ts.sort_by(|a, b| a.total_cmp(b));
        let t = ts[ts.len() / 2];
        println!("m{m} n{n} k{k} ld{ld} acc{acc}: {:.1} us, {:.1} GFLOP/s", t * 1e6, 2.0 * (m * n * k) as f64 / t / 1e9);
    }
}
