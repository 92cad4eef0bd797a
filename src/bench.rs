//! Benchmarks that print numbers (`dlo bench ...`). Tests never assert timings; these do not
//! assert anything, they measure.

use std::time::Instant;

use nalgebra::Vector3;

use crate::dataset::tsv::{read_split, write_split};
use crate::dataset::{COLUMNS, Sample};
use crate::geometry::EulerXyz;

/// Median of `f`'s wall time over `reps` runs after `warmup` runs [s].
pub fn median_time<F: FnMut()>(warmup: usize, reps: usize, mut f: F) -> f64 {
    for _ in 0..warmup {
        f();
    }
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(|a, b| a.total_cmp(b));
    t[t.len() / 2]
}

fn synthetic_sample(k: usize) -> Sample {
    let f = |i: usize| (((i * 2654435761 + k * 40503) % 100_000) as f64) / 100_000.0 - 0.5;
    let state = |o: usize| std::array::from_fn(|i| Vector3::new(f(o + 3 * i) * 0.5, f(o + 3 * i + 1) * 0.2, f(o + 3 * i + 2) * 0.2));
    Sample {
        r_left_0: EulerXyz::new(f(1), f(2), f(3)).to_matrix(),
        r_right_0: EulerXyz::new(f(4), f(5), f(6)).to_matrix(),
        t_left_0: Vector3::new(f(7), f(8), f(9)),
        state_0: state(10),
        r_left_1: EulerXyz::new(f(11), f(12), f(13)).to_matrix(),
        r_right_1: EulerXyz::new(f(14), f(15), f(16)).to_matrix(),
        t_left_1: Vector3::new(f(17), f(18), f(19)),
        state_1: state(300),
    }
}

/// Writes a synthetic split of about `megabytes` MB and times writing and reading it.
pub fn dataset_io(megabytes: f64) -> std::io::Result<String> {
    let dir = std::env::temp_dir().join(format!("dlo-bench-io-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let path = dir.join("train.tsv");
    // 426 numbers of 24-25 bytes each per line.
    let per_line = COLUMNS as f64 * 24.6;
    let n = ((megabytes * 1e6) / per_line).ceil() as usize;
    let samples: Vec<Sample> = (0..n).map(synthetic_sample).collect();
    let t_write = Instant::now();
    write_split(&path, &samples).map_err(std::io::Error::other)?;
    let write_s = t_write.elapsed().as_secs_f64();
    let size = std::fs::metadata(&path)?.len() as f64 / 1e6;
    let read_s = median_time(1, 5, || {
        let _ = read_split(&path);
    });
    let back = read_split(&path).map_err(std::io::Error::other)?;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(format!(
        "dataset io: {n} samples, {size:.1} MB split\n  write {write_s:.3} s ({:.0} MB/s)\n  read + validate (median of 5) {read_s:.3} s ({:.0} MB/s), {} samples read back\n",
        size / write_s,
        size / read_s,
        back.len()
    ))
}
